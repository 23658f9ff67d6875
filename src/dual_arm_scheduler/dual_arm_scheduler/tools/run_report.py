"""What a recorded run looked like: a Gantt chart of both arms' phases and an animated GIF, from the bag.

Everything is read back from the rosbag2 the recorder wrote (not from the nodes' memory), so the
pictures show what was really published: the executor's phase feedback gives the Gantt bars, the
joint states and workspace states give the animation frames. ROS-free: `rosbags` reads the bag.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
from rosbags.rosbag2 import Reader
from rosbags.typesys.store import Typestore

JOINT_STATES = '/joint_states'
WORKSPACE_STATE = '/workspace/state'
EXECUTOR_FEEDBACK = '/executor/execute_joint_action/_action/feedback'
EXECUTOR_STATUS = '/executor/execute_joint_action/_action/status'
GOAL_SUCCEEDED = 4
PHASE_COLOURS = {'planning': '#bbbbbb', 'transit': '#4c72b0', 'grasp': '#dd8452',
                 'transfer': '#55a868', 'release': '#c44e52'}


@dataclass
class GoalTimeline:
    """One executor goal: when each phase started (seconds since the run's start, cell time)."""

    goal_id: bytes
    phase_starts: list[tuple[str, float]] = field(default_factory=list)
    end_s: float = float('nan')
    status: int = 0


@dataclass
class RunRecording:
    """The parts of a bag the report draws from, on one clock: cell seconds since the first message."""

    topic_counts: dict[str, int]
    joint_names: list[str]
    joint_t_s: np.ndarray            # [T]
    joint_q: np.ndarray              # [T, J]
    workspace: list[tuple[float, object]]   # (t_s, WorkspaceState) in time order
    goals: list[GoalTimeline]

    def active_window_s(self, margin_s: float = 0.5) -> tuple[float, float]:
        """From the first executor goal to the last one's end (the part worth drawing)."""
        if not self.goals:
            return 0.0, float(self.joint_t_s[-1]) if self.joint_t_s.size else 0.0
        ends = [g.end_s for g in self.goals if np.isfinite(g.end_s)] or [self.goals[-1].phase_starts[-1][1]]
        return max(0.0, self.goals[0].phase_starts[0][1] - margin_s), max(ends) + margin_s


def _namespaced(topic: str, namespace: str) -> str:
    return f"{namespace.rstrip('/')}{topic}" if namespace not in ('', '/') else topic


def read_recording(bag_dir: Path | str, typestore: Typestore, time_scale: float = 1.0,
                   namespace: str = '') -> RunRecording:
    """Read a bag written by the recorder; times become cell seconds (wall x time_scale)."""
    topics = {name: _namespaced(name, namespace) for name in
              (JOINT_STATES, WORKSPACE_STATE, EXECUTOR_FEEDBACK, EXECUTOR_STATUS)}
    counts: Counter = Counter()
    joint_names: list[str] = []
    joint_t, joint_q, workspace = [], [], []
    goals: dict[bytes, GoalTimeline] = {}
    t0_ns = None
    with Reader(bag_dir) as reader:
        for connection, t_ns, raw in reader.messages():
            counts[connection.topic] += 1
            if connection.topic not in topics.values():
                continue
            t0_ns = t_ns if t0_ns is None else t0_ns
            t_s = (t_ns - t0_ns) * 1e-9 * time_scale
            msg = typestore.deserialize_cdr(raw, connection.msgtype)
            if connection.topic == topics[JOINT_STATES]:
                joint_names = list(msg.name)
                joint_t.append(t_s)
                joint_q.append(np.asarray(msg.position, float))
            elif connection.topic == topics[WORKSPACE_STATE]:
                workspace.append((t_s, msg))
            elif connection.topic == topics[EXECUTOR_FEEDBACK]:
                goal = goals.setdefault(bytes(msg.goal_id.uuid), GoalTimeline(bytes(msg.goal_id.uuid)))
                if not goal.phase_starts or goal.phase_starts[-1][0] != msg.feedback.phase:
                    goal.phase_starts.append((msg.feedback.phase, t_s))
            else:
                for status in msg.status_list:
                    goal = goals.setdefault(bytes(status.goal_info.goal_id.uuid),
                                            GoalTimeline(bytes(status.goal_info.goal_id.uuid)))
                    if status.status >= GOAL_SUCCEEDED and goal.status < GOAL_SUCCEEDED:
                        goal.end_s = t_s
                    goal.status = int(status.status)
    ordered = sorted((g for g in goals.values() if g.phase_starts), key=lambda g: g.phase_starts[0][1])
    q = np.array(joint_q) if joint_q else np.zeros((0, len(joint_names)))
    return RunRecording(dict(counts), joint_names, np.array(joint_t), q, workspace, ordered)


def gantt_chart(recording: RunRecording, steps: Sequence[tuple[int, int]], path: Path | str,
                title: str = '') -> Path:
    """Both arms' phases over time: one row per arm, a bar per phase of each succeeded goal.

    `steps` are the executed joint actions (task ids, -1 = idle) in order; the succeeded executor
    goals are matched to them in order (failed goals, planned but never moved, are drawn grey on
    both rows), and a goal after the last step is the return home.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(11, 2.8))
    step_index = 0
    for goal in recording.goals:
        succeeded = goal.status == GOAL_SUCCEEDED
        if succeeded and step_index < len(steps):
            tasks, label = steps[step_index], f'{step_index + 1}'
            step_index += 1
        elif succeeded:
            tasks, label = (-2, -2), 'home'
        else:
            tasks, label = (-3, -3), 'x'
        bounds = [t for _, t in goal.phase_starts[1:]] + [goal.end_s]
        for (phase, start), end in zip(goal.phase_starts, bounds):
            if not np.isfinite(end) or end <= start:
                continue
            for row, task in enumerate(tasks):
                moving = task != -1 and (phase in ('planning', 'transit', 'transfer') or task >= 0)
                colour = PHASE_COLOURS.get(phase, '#999999') if moving else '#eeeeee'
                ax.barh(1 - row, end - start, left=start, height=0.6, color=colour, edgecolor='white',
                        linewidth=0.5)
        first = goal.phase_starts[0][1]
        ax.text(first, 1.45, label if tasks[0] < -1 else f'{label}', fontsize=7, ha='left')
        for row, task in enumerate(tasks):
            if task >= 0:
                ax.text(first + 0.05, 1 - row, str(task), fontsize=7, va='center', color='white')
    ax.set_yticks([1, 0], ['left arm', 'right arm'])
    ax.set_xlim(*recording.active_window_s())
    ax.set_xlabel('time since the recording started [s, cell clock]')
    ax.set_ylim(-0.5, 1.8)
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in PHASE_COLOURS.values()]
    ax.legend(handles, PHASE_COLOURS.keys(), ncol=5, loc='upper right', fontsize=7, frameon=False,
              bbox_to_anchor=(1.0, 1.28))
    ax.set_title(title, fontsize=9, loc='left')
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def animation_gif(recording: RunRecording, renderer, path: Path | str, fps: float = 8.0,
                  cell_seconds_per_frame: float = 0.25, joint_order: Sequence[str] | None = None) -> Path:
    """Frames of the cell every `cell_seconds_per_frame`, boxes where the workspace state puts them."""
    import imageio.v2 as imageio

    from dual_arm_sim.render import BoxView

    if recording.joint_t_s.size == 0:
        raise ValueError('the bag holds no joint_states: nothing to animate')
    order = [recording.joint_names.index(name) for name in (joint_order or recording.joint_names)]
    ws_times = np.array([t for t, _ in recording.workspace])
    frames = []
    for t_s in np.arange(*recording.active_window_s(), cell_seconds_per_frame):
        k = min(int(np.searchsorted(recording.joint_t_s, t_s)), recording.joint_t_s.size - 1)
        q = recording.joint_q[k][order]
        renderer.set_joints(q)
        boxes = []
        if ws_times.size:
            state = recording.workspace[max(0, int(np.searchsorted(ws_times, t_s, side='right')) - 1)][1]
            boxes = _box_views(state, renderer, BoxView)
        frames.append(renderer.render(q, boxes))
    path = Path(path)
    imageio.mimsave(path, frames, duration=1.0 / fps, loop=0)
    return path


def _box_views(state, renderer, box_view) -> list:
    held = {arm.holding: index for index, arm in enumerate(state.arms) if arm.holding >= 0}
    views = []
    for task in state.tasks:
        size = (task.size.x, task.size.y, task.size.z)
        if task.id in held:
            tip = renderer.fingertip_xyz(held[task.id])
            xyz = (tip[0], tip[1], tip[2] - 0.5 * task.size.z)
            views.append(box_view(xyz, _yaw(task.pick_pose.orientation), size))
            continue
        done = task.status == 2
        pose = task.place_pose if done else task.pick_pose
        views.append(box_view((pose.position.x, pose.position.y, pose.position.z),
                              _yaw(pose.orientation), size, done))
    return views


def _yaw(q) -> float:
    return float(np.arctan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z)))

"""What a recorded run looked like: a Gantt chart of both arms' phases and an animated GIF, from the bag.

Everything is read back from the rosbag2 the recorder wrote (not from the nodes' memory), so the
pictures show what was really published: the executor's ExecutedJointAction records (each phase's
start and end on the cell's clock, the measured duration) give the Gantt bars and the cost rebuilt
from the bag; the joint states and workspace states give the animation frames. ROS-free: `rosbags`
reads the bag.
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
EXECUTED = '/executor/executed_joint_actions'
CLOCK = '/clock'
MOTION_PHASES = ('transit', 'transfer')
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
    executed: list = field(default_factory=list)   # ExecutedJointAction records, in publishing order

    def rebuilt_cost_s(self) -> float:
        """The run's cost from the bag alone: the measured durations of the succeeded joint actions
        (what the scheduler adds up as the rearrangement's total cost)."""
        return float(sum(record.duration for record in self.executed if record.success))

    def active_window_s(self, margin_s: float = 0.5) -> tuple[float, float]:
        """From the first executor goal to the last one's end (the part worth drawing)."""
        if not self.goals:
            return 0.0, float(self.joint_t_s[-1]) if self.joint_t_s.size else 0.0
        ends = [g.end_s for g in self.goals if np.isfinite(g.end_s)] or [self.goals[-1].phase_starts[-1][1]]
        return max(0.0, self.goals[0].phase_starts[0][1] - margin_s), max(ends) + margin_s


def _namespaced(topic: str, namespace: str) -> str:
    return f"{namespace.rstrip('/')}{topic}" if namespace not in ('', '/') else topic


def cell_clock(reader: Reader, typestore: Typestore, clock_topic: str):
    """bag time [ns] -> cell seconds, from the /clock messages the bag holds (the simulator's clock as
    it was received, so a changed or paused time_scale is followed); None when it holds none."""
    connections = [c for c in reader.connections if c.topic == clock_topic]
    if not connections:
        return None
    bag_ns, cell_s = [], []
    for connection, t_ns, raw in reader.messages(connections=connections):
        stamp = typestore.deserialize_cdr(raw, connection.msgtype).clock
        bag_ns.append(t_ns)
        cell_s.append(stamp.sec + 1e-9 * stamp.nanosec)
    if not bag_ns:
        return None
    bag_ns, cell_s = np.array(bag_ns, np.float64), np.array(cell_s)
    return lambda t_ns: float(np.interp(float(t_ns), bag_ns, cell_s))


def read_recording(bag_dir: Path | str, typestore: Typestore, time_scale: float = 1.0,
                   namespace: str = '') -> RunRecording:
    """Read a bag written by the recorder; times become cell seconds since the first message read:
    through the bag's /clock when it has one, else wall x `time_scale`."""
    topics = {name: _namespaced(name, namespace) for name in
              (JOINT_STATES, WORKSPACE_STATE, EXECUTOR_FEEDBACK, EXECUTOR_STATUS, EXECUTED)}
    counts: Counter = Counter()
    joint_names: list[str] = []
    joint_t, joint_q, workspace = [], [], []
    goals: dict[bytes, GoalTimeline] = {}
    executed = []
    t0_s = None
    with Reader(bag_dir) as reader:
        to_cell_s = cell_clock(reader, typestore, _namespaced(CLOCK, namespace)) or \
            (lambda t_ns: t_ns * 1e-9 * time_scale)
        for connection, t_ns, raw in reader.messages():
            counts[connection.topic] += 1
            if connection.topic not in topics.values():
                continue
            t0_s = to_cell_s(t_ns) if t0_s is None else t0_s
            t_s = to_cell_s(t_ns) - t0_s
            msg = typestore.deserialize_cdr(raw, connection.msgtype)
            if connection.topic == topics[JOINT_STATES]:
                joint_names = list(msg.name)
                joint_t.append(t_s)
                joint_q.append(np.asarray(msg.position, float))
            elif connection.topic == topics[WORKSPACE_STATE]:
                workspace.append((t_s, msg))
            elif connection.topic == topics[EXECUTED]:
                executed.append(msg)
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
    return RunRecording(dict(counts), joint_names, np.array(joint_t), q, workspace, ordered, executed)


def _seconds(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


def cost_timeline(executed: Sequence) -> list[tuple[int, object, str, float, float]]:
    """(step, record, phase, start, end) of every motion phase of the succeeded joint actions, laid
    end to end on the cost axis: each bar as long as its measured duration on the cell's clock, so
    the last end is the rebuilt cost (gripper phases and planning are not part of the cost)."""
    bars, at_s = [], 0.0
    succeeded = [r for r in executed if r.success]
    for step, record in enumerate(succeeded, start=1):
        for name, start, end in zip(record.phase_names, record.phase_starts, record.phase_ends):
            if name in MOTION_PHASES:
                length_s = _seconds(end) - _seconds(start)
                bars.append((step, record, name, at_s, at_s + length_s))
                at_s += length_s
    return bars


def gantt_chart(recording: RunRecording, path: Path | str, title: str = '') -> Path:
    """Both arms' motion phases on the cost axis: one row per arm, a bar per transit and transfer of
    each succeeded joint action (grey where the arm idles), from the bag's ExecutedJointAction
    records; the chart spans exactly the rebuilt cost."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    bars = cost_timeline(recording.executed)
    if not bars:
        raise ValueError('the bag holds no succeeded ExecutedJointAction record: nothing to draw')
    fig, ax = plt.subplots(figsize=(11, 2.8))
    last_step = 0
    for step, record, phase, start_s, end_s in bars:
        tasks = (record.action.left_task, record.action.right_task)
        home = tasks == (-1, -1)
        for row, task in enumerate(tasks):
            colour = PHASE_COLOURS[phase] if task >= 0 or home else '#eeeeee'
            ax.barh(1 - row, end_s - start_s, left=start_s, height=0.6, color=colour, edgecolor='white',
                    linewidth=0.5)
            if task >= 0 and phase == 'transit':
                ax.text(start_s + 0.05, 1 - row, str(task), fontsize=7, va='center', color='white')
        if step != last_step:
            ax.text(start_s, 1.45, 'home' if home else str(step), fontsize=7, ha='left')
            last_step = step
    span_s = bars[-1][4]
    ax.set_yticks([1, 0], ['left arm', 'right arm'])
    ax.set_xlim(0.0, span_s)
    ax.set_xlabel('measured motion time, joint actions end to end [s, cell clock]')
    ax.set_ylim(-0.5, 1.8)
    shown = {k: PHASE_COLOURS[k] for k in MOTION_PHASES}
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in shown.values()]
    ax.legend(handles, shown.keys(), ncol=2, loc='upper right', fontsize=7, frameon=False,
              bbox_to_anchor=(1.0, 1.28))
    ax.set_title(f'{title}{"; " if title else ""}total {span_s:.2f} s', fontsize=9, loc='left')
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def animation_gif(recording: RunRecording, renderer, path: Path | str, fps: float = 10.0,
                  cell_seconds_per_frame: float = 0.25, joint_order: Sequence[str] | None = None) -> Path:
    """Frames of the cell every `cell_seconds_per_frame`, boxes where the workspace state puts them,
    played at `fps` (GIF delays are whole centiseconds: 1000 / fps should be a multiple of 10 ms)."""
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
    imageio.mimsave(path, frames, duration=1000.0 / fps, loop=0)   # GIF frame delays are in ms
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

"""Soak: N rearrangements back to back on one running suite, with faults injected at random.

    python bench/bench_soak.py [--quick] [--goals 20] [--n 6] [--seed 0] [--time-scale 3]

The four nodes run as separate processes (as bringup starts them, but unsupervised, so that the
cost predictor can be killed and restarted mid-soak); each goal starts from `simulator/reset`
and draws one fault: none, a failing first joint action (the executor's `fail_actions`), a cancel
once the arms move, a kill -9 + restart of the cost predictor before the goal, or a stall of the
simulator (SIGSTOP for STALL_S while the arms move, then SIGCONT). Printed: each
goal's final state, cost and its ratio to the first fault-free goal's cost (the baseline measured
in this run: the scenario and method are the same, so the ratio shows drift), the fastest joint
motion seen on joint_states as a ratio to its velocity limit (> 1 = a jump), the fastest segment
of the trajectories the executor commanded (from the measured state where the first point lies
after t = 0) against the same limits, the largest offset of a first point at t = 0, and each
node's RSS growth after the first goal (warm-up). Targets (issue 17): every goal ends with a
final state, no joint above its limit, RSS growth within a few MB.
"""
from __future__ import annotations

import argparse
import collections
import os
import random
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE.parent / 'tests'), str(HERE.parent / 'tests' / 'ros')]

FAULTS = ('none', 'fail_actions', 'cancel', 'predictor_restart', 'stall')
STALL_S = 1.5   # how long the simulator is stopped (SIGSTOP) while the arms move


def rss_mb(pid: int) -> float:
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024.0
    return float('nan')


WINDOW_S = 0.05   # cell s: joint_states compared this far apart (their stamps are their sample times)


class JointSpeed:
    """The largest |dq/dt| / limit between joint_states WINDOW_S apart, dt from their stamps (the
    simulator's are on the cell's clock, so dq/dt is in the URDF's units whatever time_scale is)."""

    def __init__(self, node, limits: np.ndarray, home_q: np.ndarray):
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import JointState
        self.limits, self.home_q = limits, home_q
        self.worst = 0.0
        self.worst_at = ''                 # where the fastest motion was seen (stamps, joint, step)
        self._recent = collections.deque(maxlen=200)
        self._teleport = (0.0, 0.0)   # stamp interval of a simulator/reset: its jump home is no motion
        self._latest_t = 0.0
        self._latest_q = home_q
        node.create_subscription(JointState, 'joint_states', self._on, qos_profile_sensor_data)

    def around_reset(self, reset) -> None:
        """The reset's jump home is left out: from the last sample before the call to the first one
        seen at home after it (this subscriber may see samples late, so the call's return alone
        does not bound it)."""
        from harness import wait_for

        start = self._latest_t
        reset()
        assert wait_for(lambda: self._latest_t > start and np.max(np.abs(self._latest_q - self.home_q)) < 1e-6,
                        10.0), 'no joint_states at home after the reset'
        self._teleport = (start, self._latest_t)

    def _on(self, msg) -> None:
        t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        q = np.asarray(msg.position, float)
        self._latest_t, self._latest_q = max(self._latest_t, t), q
        earlier = [(t0, q0) for t0, q0 in self._recent if t - t0 >= WINDOW_S]
        if earlier:
            t0, q0 = earlier[-1]
            straddles = t0 <= self._teleport[1] and t > self._teleport[0]
            if not straddles:
                ratio = np.abs(q - q0) / (t - t0) / self.limits
                if float(np.max(ratio)) > self.worst:
                    j = int(np.argmax(ratio))
                    self.worst = float(ratio[j])
                    self.worst_at = (f'joint {j} moved {q[j] - q0[j]:+.4f} rad between stamps {t0:.3f} and '
                                     f'{t:.3f} s')
        self._recent.append((t, q))


class CommandedSpeed:
    """What the executor commands, checked against the state the simulator took it in: each
    trajectory's 'accepted' report (arm_controller/status) gives its start on the cell's clock, and
    the measured state then is interpolated between the joint_states stamped around it. Recorded:
    the largest |dq/dt| / limit over the trajectory's segments (the first one from that state when
    the first point lies after t = 0) and the largest distance of a first point at t = 0 from that
    state (a jump no speed would show); `rejected` counts the trajectories the simulator refused,
    `stops` the empty ones (the controller's braking stop, built from its own state)."""

    def __init__(self, node, joint_names: list[str], limits: np.ndarray):
        from diagnostic_msgs.msg import DiagnosticStatus
        from rclpy.qos import QoSProfile
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory
        self.joint_names, self.limits = joint_names, limits
        self.worst = 0.0
        self.worst_start_offset_rad = 0.0
        self.checked = self.rejected = self.stops = 0
        self._states: collections.deque = collections.deque(maxlen=1000)   # (stamp s, q in joint_names order)
        self._sent: collections.deque = collections.deque()                 # trajectories not yet reported
        self._accepted: list = []                                           # (start s, trajectory) to check
        self._error = DiagnosticStatus.ERROR
        node.create_subscription(JointState, 'joint_states', self._on_state, QoSProfile(depth=200))
        node.create_subscription(JointTrajectory, 'arm_controller/joint_trajectory', lambda msg: self._sent.append(msg),
                                 QoSProfile(depth=50))
        node.create_subscription(DiagnosticStatus, 'arm_controller/status', self._on_status, QoSProfile(depth=50))

    def _on_status(self, msg) -> None:
        if msg.message != 'accepted' and msg.level != self._error or not self._sent:
            return
        trajectory = self._sent.popleft()
        if msg.level == self._error:
            self.rejected += 1
            return
        start_s = float({kv.key: kv.value for kv in msg.values}['start_s'])
        self._accepted.append((start_s, trajectory))

    def _on_state(self, msg) -> None:
        by_name = dict(zip(msg.name, msg.position))
        if not all(name in by_name for name in self.joint_names):
            return
        stamp_s = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        self._states.append((stamp_s, np.array([by_name[n] for n in self.joint_names])))
        ready = [a for a in self._accepted if a[0] <= stamp_s]
        self._accepted = [a for a in self._accepted if a[0] > stamp_s]
        for start_s, trajectory in ready:
            self._check(trajectory, self._state_at(start_s))

    def _state_at(self, t_s: float) -> np.ndarray:
        stamps = np.array([t for t, _ in self._states])
        k = int(np.clip(np.searchsorted(stamps, t_s), 1, len(stamps) - 1)) if len(stamps) > 1 else 0
        if len(stamps) < 2 or stamps[k] == stamps[k - 1]:
            return self._states[k][1]
        w = float(np.clip((t_s - stamps[k - 1]) / (stamps[k] - stamps[k - 1]), 0.0, 1.0))
        return self._states[k - 1][1] * (1.0 - w) + self._states[k][1] * w

    def _check(self, msg, q_all: np.ndarray) -> None:
        if not msg.points:
            self.stops += 1
            return
        index = [self.joint_names.index(name) for name in msg.joint_names]
        limits, q_start = self.limits[index], q_all[index]
        times = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in msg.points])
        positions = np.array([p.positions for p in msg.points], float)
        if times[0] > 0.0:
            times, positions = np.concatenate([[0.0], times]), np.vstack([q_start, positions])
        else:
            self.worst_start_offset_rad = max(self.worst_start_offset_rad,
                                              float(np.max(np.abs(positions[0] - q_start))))
        dt = np.diff(times)
        moving = dt > 0
        if np.any(moving):
            speed = np.abs(np.diff(positions, axis=0))[moving] / dt[moving, None]
            self.worst = max(self.worst, float(np.max(speed / limits)))
        self.checked += 1


def inject_fail_first_step(cell) -> None:
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    from dual_arm_msgs.srv import PlanSchedule

    plan = cell.call(cell.plan.call_async(PlanSchedule.Request(method='greedy')), 60.0, 'plan')
    first = plan.schedule.steps[0]
    client = AsyncParameterClient(cell.node, 'executor')
    client.wait_for_services(timeout_sec=10.0)
    parameter = Parameter('fail_actions', Parameter.Type.STRING_ARRAY,
                          [f'{first.left_task},{first.right_task}'])
    cell.call(client.set_parameters([parameter]), 10.0, 'set fail_actions')


def run_goal(cell, fault: str, restart, speed: JointSpeed) -> tuple[str, float, int, str]:
    from action_msgs.msg import GoalStatus

    if fault == 'predictor_restart':
        restart('cost_predictor')
    speed.around_reset(cell.fresh_scenario)
    if fault == 'fail_actions':
        inject_fail_first_step(cell)
    before = len(cell.trajectories)
    handle = cell.send_goal()
    if fault == 'cancel':
        cell.wait_moving(before, handle)
        cell.call(handle.cancel_goal_async(), 10.0, 'cancel')
    if fault == 'stall':
        cell.wait_moving(before, handle)
        simulator = cell.processes['simulator']
        simulator.send_signal(signal.SIGSTOP)
        time.sleep(STALL_S)     # the fault is a stall of this length
        simulator.send_signal(signal.SIGCONT)
    outcome = cell.call(handle.get_result_async(), 300.0, 'rearrange result')
    names = {GoalStatus.STATUS_SUCCEEDED: 'SUCCEEDED', GoalStatus.STATUS_CANCELED: 'CANCELED',
             GoalStatus.STATUS_ABORTED: 'ABORTED'}
    return (names.get(outcome.status, f'status {outcome.status}'), float(outcome.result.total_cost),
            int(outcome.result.step_backs), outcome.result.message)


def soak(args, out: Path) -> int:
    import rclpy
    from rclpy.context import Context

    from harness import stop_child, wait_for
    from test_faults import NODES, READY_WORDS, Cell, _params_file
    from dual_arm_sim.cell import Cell as CellModel

    model = CellModel()
    limits = np.asarray(model.velocity_limits, float)
    joint_names = list(model.all_joint_names)
    home_q = np.asarray(model.home_q(), float)
    model.close()
    context = Context()
    rclpy.init(context=context)
    params = _params_file(out, n_tasks=args.n, time_scale=args.time_scale)
    cell = Cell(context, out, params)
    speed = JointSpeed(cell.node, limits, home_q)
    commanded = CommandedSpeed(cell.node, joint_names, limits)

    def restart(name: str) -> None:
        cell.processes[name].kill()
        cell.processes[name].wait(timeout=10.0)
        child = cell.start(name)
        assert wait_for(lambda: any(w in child.log_path.read_text() for w in READY_WORDS), 120.0)
        cell.wait_up()

    rng = random.Random(args.seed)
    draws = [fault for _ in range(args.goals // len(FAULTS) + 1)   # shuffled rounds: every fault
             for fault in rng.sample(FAULTS, len(FAULTS))]          # appears in the first 1 + 5 goals
    faults = ['none'] + draws[:args.goals - 1]
    rows, rss_start = [], {}
    try:
        for name in NODES:
            cell.start(name)
        cell.wait_up()
        for k in range(args.goals):
            fault = faults[k]
            t0 = time.monotonic()
            (worst_before, worst_at_before), speed.worst = (speed.worst, speed.worst_at), 0.0
            status, cost, step_backs, message = run_goal(cell, fault, restart, speed)
            goal_speed = speed.worst
            if worst_before > goal_speed:
                speed.worst, speed.worst_at = worst_before, worst_at_before
            elif goal_speed > 1.05:
                speed.worst_at += f' (goal {k})'
            rows.append((k, fault, status, cost, step_backs, time.monotonic() - t0, message))
            if k == 0:
                rss_start = {n: rss_mb(p.pid) for n, p in cell.processes.items()}
            print(f'goal {k:2d} {fault:17s} {status:9s} cost {cost:7.2f} s  step-backs {step_backs}  '
                  f'{rows[-1][5]:5.1f} s wall  fastest joint / limit {goal_speed:.2f}', flush=True)
        rss_end = {n: rss_mb(p.pid) for n, p in cell.processes.items()}
    finally:
        for child in cell.processes.values():
            stop_child(child)
        cell.close()
        rclpy.try_shutdown(context=context)
    return report(rows, rss_start, rss_end, speed.worst, speed.worst_at, commanded)


def report(rows, rss_start, rss_end, worst_speed: float, worst_at: str, commanded: CommandedSpeed) -> int:
    baseline = rows[0][3]
    clean = [r for r in rows if r[1] in ('none', 'predictor_restart', 'fail_actions') and r[2] == 'SUCCEEDED']
    expected = {'none': ('SUCCEEDED',), 'predictor_restart': ('SUCCEEDED',),
                'fail_actions': ('SUCCEEDED',), 'cancel': ('CANCELED',),
                'stall': ('SUCCEEDED', 'ABORTED')}   # the executor may time out while stalled
    as_expected = sum(r[2] in expected[r[1]] for r in rows)
    final = all(r[2] in ('SUCCEEDED', 'CANCELED', 'ABORTED') and r[6] for r in rows)
    drift = [r[3] / baseline for r in clean[1:]] or [1.0]
    print(f'\ngoals: {len(rows)}, ended as expected: {as_expected}/{len(rows)}, every goal a final state '
          f'and a message: {final}')
    print(f'cost / first goal (fault-free and fail_actions goals that succeeded): '
          f'min {min(drift):.3f}  max {max(drift):.3f}')
    print(f'fastest joint motion seen / its velocity limit: {worst_speed:.3f} (> 1.05 = a jump)'
          + (f': {worst_at}' if worst_speed > 1.05 else ''))
    print(f'commanded trajectories checked: {commanded.checked} ({commanded.stops} of them braking stops, '
          f'{commanded.rejected} refused by the simulator); fastest segment / its velocity limit: {commanded.worst:.3f} (> 1.05 = a commanded '
          f'jump); largest first point at t = 0 from the state it was accepted in: '
          f'{commanded.worst_start_offset_rad:.4f} rad (the simulator refuses > 0.05)')
    print('RSS after the first goal -> at the end [MB]  (growth)')
    for name in rss_end:
        start = rss_start.get(name, float('nan'))
        note = ' (restarted during the soak)' if name == 'cost_predictor' and any(
            r[1] == 'predictor_restart' for r in rows) else ''
        print(f'  {name:15s} {start:8.1f} -> {rss_end[name]:8.1f}  ({rss_end[name] - start:+.1f}){note}')
    for r in rows:
        if r[2] not in expected[r[1]] or r[2] == 'ABORTED':
            print(f'  goal {r[0]} ({r[1]}): {r[2]}: {r[6]}')
    return 0 if final else 1


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='7 goals of 4 tasks')
    parser.add_argument('--goals', type=int, default=20)
    parser.add_argument('--n', type=int, default=6, help='tasks in the scenario')
    parser.add_argument('--seed', type=int, default=0, help='seed of the fault draw')
    parser.add_argument('--time-scale', type=float, default=3.0)
    args = parser.parse_args()
    if args.quick:
        args.goals, args.n = 7, 4
    from domain_coordinator import domain_id
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('FASTDDS_BUILTIN_TRANSPORTS', 'UDPv4')
    with domain_id() as domain, tempfile.TemporaryDirectory(prefix='soak-') as out:
        os.environ['ROS_DOMAIN_ID'] = str(domain)
        print(f'soak: {args.goals} goals, n = {args.n}, time_scale {args.time_scale}, '
              f'ROS_DOMAIN_ID {domain}', flush=True)
        return soak(args, Path(out))


if __name__ == '__main__':
    sys.exit(main())

"""The executor's sequencing core (core.sequencer) without ROS, against a cell made of the
simulator's own cores: the one trajectory validator, the TrajectoryFollower, the World (grasp,
release, DONE) and the cell's FK, on a virtual clock (sleep advances it), so a whole joint action
runs in milliseconds and deterministically."""
from __future__ import annotations

import math

import numpy as np
import pytest

from dual_arm_scheduler.core.execution import ExecutionConfig, FaultInjector, WorkspaceSnapshot
from dual_arm_scheduler.core.sequencer import ErrorCode, Measured, Sequencer, SequencerConfig
from dual_arm_sim.cell import LEFT, RIGHT, Cell
from dual_arm_sim.motion import IDLE, MotionOracle, OracleConfig
from dual_arm_sim.scenario import Task, sample_scenario
from dual_arm_sim.trajectory import (JointLimits, Tolerances, TrajectoryRejected, points_of,
                                     validate_trajectory)
from dual_arm_sim.trajectory_follower import TrajectoryFollower
from dual_arm_sim.world import GripperRefused, World, WorldConfig

N_TASKS, SEED = 5, 3


class VirtualCell:
    """A CellPort over the simulator's cores. `stall_after_s`: joint_states stop arriving from
    then on (a paused driver); `_bump` is added to the measured state (a lagging measurement)."""

    def __init__(self, cell: Cell, scenario) -> None:
        table = cell.config.table
        self.cell = cell
        self.world = World(scenario, WorldConfig(table_top_z_m=table.top_z_m,
                                                 table_centre_xy=tuple(table.centre_xy),
                                                 table_size_xy=tuple(table.size_xy)))
        self.limits = JointLimits.from_cell(cell)
        self.follower = TrajectoryFollower(cell.home_q())
        self.t_s = 0.0
        self.sent: list = []
        self.stops = 0
        self.refuse_stop = False                # a controller without "stop and hold" (ROS 2 JTC)
        self.rejected: list[str] = []
        self.stall_after_s = math.inf
        self._bump = np.zeros(len(self.limits.joint_names))
        self.cell_clock = False                 # motion limits on the cell's clock (cell_s)?
        self.paused = (math.inf, math.inf)      # wall span (t_s) over which the cell's clock stops
        self.start_delay_s = 0.0                # a trajectory starts (and says so) this long after it is sent
        self._started_s = 0.0

    def cell_s(self) -> float:
        """The cell's clock: wall time less the time it was paused (its motions freeze)."""
        start, end = self.paused
        return self.t_s - max(0.0, min(self.t_s, end) - start)

    # CellPort
    def now_s(self) -> float:
        return self.t_s

    def motion_now_s(self) -> float:
        return self.cell_s() if self.cell_clock else self.t_s

    def motion_clock_is_cell(self) -> bool:
        return self.cell_clock

    def time_scale(self) -> float:
        return 1.0                              # cell_s runs at wall rate (but while paused)

    def sleep(self, duration_s: float) -> None:
        self.t_s += duration_s

    def measured(self) -> Measured:
        t = min(self.t_s, self.stall_after_s)
        q, v = self.follower.sample(self.cell_s() - (self.t_s - t))
        return Measured(q + self._bump, v, self.t_s - t)

    def workspace(self) -> WorkspaceSnapshot:
        w = self.world
        tasks = tuple(Task(t.id, w.picks[k], t.place, t.size_m) for k, t in enumerate(w.scenario.tasks))
        holding = tuple(IDLE if w.holding(a) is None else w.scenario.tasks[w.holding(a)].id for a in (LEFT, RIGHT))
        q, _ = self.follower.sample(self.cell_s())
        return WorkspaceSnapshot(tasks, tuple(w.status), tuple(self.limits.joint_names), q, holding,
                                 tuple(w.location))

    def send(self, trajectory) -> None:
        """What the simulator does with a trajectory: validate against its state, then follow."""
        self.sent.append(trajectory)
        q_now, _ = self.follower.sample(self.cell_s())
        try:
            checked = validate_trajectory(trajectory.joint_names, points_of(trajectory), self.limits, q_now,
                                          Tolerances(0.05))
        except TrajectoryRejected as error:
            self.rejected.append(str(error))
            return
        self.follower.start(checked, self.cell_s() + self.start_delay_s)
        self._started_s = self.motion_now_s() + self.start_delay_s

    def motion_started_s(self, sent_wall_s: float) -> float | None:
        return self._started_s if self.motion_now_s() >= self._started_s else None

    def stop(self) -> None:
        """What the simulator does with a trajectory of no points: brake from its own state."""
        self.stops += 1
        if self.refuse_stop:
            self.rejected.append('empty points')
            return
        self.follower.brake(self.cell_s(), self.limits)

    def controller_error_since(self, wall_s: float) -> str:
        return self.rejected[-1] if self.rejected else ''

    def command_grippers(self, arms, close: bool):
        q, _ = self.follower.sample(self.cell_s())
        n = self.cell.n_joints
        out = []
        for arm in arms:
            tip = self.cell.fk(arm, q[arm * n:(arm + 1) * n])
            try:
                (self.world.grasp if close else self.world.release)(arm, *tip)
                out.append((True, ''))
            except GripperRefused as refusal:
                out.append((False, str(refusal)))
        return out


class Goal:
    """A GoalPort that asks to cancel during the named phase once the joint action's progress
    (0..1 over all phases) reaches `at_progress`."""

    def __init__(self, cancel_in: str | None = None, at_progress: float = 0.0) -> None:
        self.cancel_in, self.at_progress = cancel_in, at_progress
        self.phases: list[str] = []
        self.progress: list[float] = []
        self._cancel = False

    def cancel_requested(self) -> bool:
        return self._cancel

    def feedback(self, phase: str, progress: float) -> None:
        self.phases.append(phase)
        self.progress.append(progress)
        if phase == self.cancel_in and progress >= self.at_progress:
            self._cancel = True


@pytest.fixture(scope='module')
def setup():
    cell = Cell()
    scenario = sample_scenario(cell, N_TASKS, seed=SEED)
    oracle = MotionOracle(cell, scenario, OracleConfig())
    q = cell.home_q()
    pair = next(((i, j) for i in range(N_TASKS) for j in range(N_TASKS)
                 if i != j and oracle.plan_joint_action(q, i, j).feasible), None)
    assert pair is not None, 'no feasible two-arm joint action in the test scenario'
    yield cell, scenario, pair
    cell.close()


def _sequencer(cell, config=SequencerConfig(), faults=None) -> Sequencer:
    oracles = {}

    def oracle_for(snapshot, planning_time_s):
        key = snapshot.tasks
        if key not in oracles:
            oracles[key] = MotionOracle(cell, snapshot.scenario(cell.config.config_hash()),
                                        OracleConfig(planning_time_s=planning_time_s))
        return oracles[key]
    return Sequencer(JointLimits.from_cell(cell), oracle_for, config, faults)


def _ids(scenario, pair):
    return scenario.tasks[pair[0]].id, scenario.tasks[pair[1]].id


def test_a_joint_action_runs_every_phase_and_places_both_boxes(setup):
    cell, scenario, pair = setup
    port = VirtualCell(cell, scenario)
    goal = Goal()
    report = _sequencer(cell).execute(*_ids(scenario, pair), port, goal)
    assert report.code is ErrorCode.SUCCESSFUL, report.message
    assert report.cell_moved and report.holding == (IDLE, IDLE)
    assert [port.world.status[k] for k in pair] == [2, 2]                # DONE
    assert report.duration_s == pytest.approx(report.planned_s, abs=0.05)
    order = [p for k, p in enumerate(goal.phases) if k == 0 or goal.phases[k - 1] != p]
    assert order == ['planning', 'transit', 'grasp', 'transfer', 'release']
    assert len(port.sent) == 2 and not port.rejected


def test_progress_never_goes_back_when_a_trajectory_starts_late(setup):
    """Until the controller confirms a start, the monitor counts from the send; the confirmed,
    later start must not set the reported progress back (seen over DDS on a loaded machine)."""
    cell, scenario, pair = setup
    port = VirtualCell(cell, scenario)
    port.start_delay_s = 0.3
    goal = Goal()
    report = _sequencer(cell).execute(*_ids(scenario, pair), port, goal)
    assert report.code is ErrorCode.SUCCESSFUL, report.message
    assert goal.progress == sorted(goal.progress) and goal.progress[-1] == pytest.approx(1.0)
    # the delay is real: some motion feedback repeats the progress reached before the start was confirmed
    assert len(set(goal.progress)) < len(goal.progress)


def test_failures_before_motion_leave_the_cell_as_it_was(setup):
    cell, scenario, pair = setup
    left, right = _ids(scenario, pair)
    port = VirtualCell(cell, scenario)
    faults = FaultInjector(frozenset({(left, right)}))
    planning = _sequencer(cell, faults=faults).execute(left, right, port, Goal())
    assert planning.code is ErrorCode.PLANNING_FAILED and not planning.cell_moved
    invalid = _sequencer(cell).execute(999, IDLE, port, Goal())
    assert invalid.code is ErrorCode.INVALID_GOAL and not invalid.cell_moved
    assert 'task id 999 is unknown' in invalid.message
    assert port.sent == []


def test_a_trajectory_is_not_sent_when_the_arms_are_not_where_it_starts(setup):
    """Between planning and sending, the measured state moved 2 rad: the executor's validation
    refuses the trajectory (no jump commanded), and says nothing moved."""
    cell, scenario, pair = setup
    port = VirtualCell(cell, scenario)
    seq = _sequencer(cell)
    real_prepare = seq._prepare

    def prepare_then_bump(run, c, g):
        phases = real_prepare(run, c, g)
        c._bump = np.zeros(12)
        c._bump[1] = 2.0
        return phases
    seq._prepare = prepare_then_bump
    report = seq.execute(*_ids(scenario, pair), port, Goal())
    assert report.code is ErrorCode.PLANNING_FAILED and not report.cell_moved
    assert 'is 2.0000 rad from the current state' in report.message
    assert port.sent == []


def test_cancel_mid_transfer_reports_the_held_boxes_and_placing_them_succeeds(setup):
    cell, scenario, pair = setup
    left, right = _ids(scenario, pair)
    port = VirtualCell(cell, scenario)
    seq = _sequencer(cell)
    canceled = seq.execute(left, right, port, Goal(cancel_in='transfer', at_progress=0.7))
    assert canceled.code is ErrorCode.CANCELED and canceled.cell_moved
    assert canceled.holding == (left, right)
    assert 'the cell moved: left arm holds task id' in canceled.message
    assert np.max(np.abs(port.measured().v)) <= ExecutionConfig().goal_velocity_tolerance_rad_s   # held
    refused = seq.execute(IDLE, IDLE, port, Goal())             # nothing else while holding
    assert refused.code is ErrorCode.INVALID_GOAL and not refused.cell_moved
    assert f'goal ({left}, {right})' in refused.message
    placed = seq.execute(left, right, port, Goal())
    assert placed.code is ErrorCode.SUCCESSFUL, placed.message
    assert placed.holding == (IDLE, IDLE) and [port.world.status[k] for k in pair] == [2, 2]
    assert not port.rejected


def test_no_hold_is_built_from_stale_joint_states(setup):
    """joint_states stop during the transit (a paused driver): the time limit runs out, and no stop
    is sent (HOLD_UNSAFE): the executor cannot see where the arms are."""
    cell, scenario, pair = setup
    port = VirtualCell(cell, scenario)
    port.stall_after_s = 0.3
    config = SequencerConfig(execution=ExecutionConfig(time_limit_scaling=1.0, time_limit_margin_s=0.2),
                             max_state_age_s=0.1)
    report = _sequencer(cell, config).execute(*_ids(scenario, pair), port, Goal())
    assert report.code is ErrorCode.HOLD_UNSAFE and report.cell_moved
    assert 'cannot hold safely' in report.message and 'no hold sent' in report.message
    assert len(port.sent) == 1 and port.stops == 0               # the transit only, no stop


def _cancel_in_transit(cell, scenario, pair, port, goal=None):
    """Cancel 6 % into the joint action (accelerating in the transit); (report, the transit's goal)."""
    report = _sequencer(cell).execute(*_ids(scenario, pair), port,
                                      goal or Goal(cancel_in='transit', at_progress=0.06))
    return report, port.sent[0].positions[-1]


def test_a_cancel_brakes_the_arms_to_rest_short_of_the_goal(setup):
    cell, scenario, pair = setup
    port = VirtualCell(cell, scenario)
    report, goal = _cancel_in_transit(cell, scenario, pair, port)
    assert report.code is ErrorCode.CANCELED and report.holding == (IDLE, IDLE)
    assert len(port.sent) == 1 and port.stops == 1 and not port.rejected   # transit, then the stop
    assert 'arms held (canceled)' in report.message, report.message
    later_s = port.cell_s() + 1.0                                # when any braking has ended
    q, v = port.follower.sample(later_s)
    assert not port.follower.moving(later_s) and not np.any(v) and np.max(np.abs(q - goal)) > 0.05


def test_a_lagging_measurement_still_stops_the_arms(setup):
    """The measured state lags the moving arms by more than the controller's start tolerance when
    the cancel comes (a loaded machine): a hold built from it would be refused, the controller's
    own stop is not, and the arms rest short of the transit goal."""
    cell, scenario, pair = setup
    port = VirtualCell(cell, scenario)

    class LaggingCancel(Goal):
        def feedback(self, phase: str, progress: float) -> None:
            super().feedback(phase, progress)
            if self._cancel:
                port._bump = np.zeros(12)
                port._bump[1] = 0.1          # the measured state is 0.1 rad off
    report, goal = _cancel_in_transit(cell, scenario, pair, port, LaggingCancel(cancel_in='transit', at_progress=0.06))
    assert report.code is ErrorCode.CANCELED and 'arms held (canceled)' in report.message, report.message
    assert port.stops == 1 and not port.rejected
    later_s = port.cell_s() + 1.0                                # when any braking has ended
    q, v = port.follower.sample(later_s)
    assert not port.follower.moving(later_s) and not np.any(v) and np.max(np.abs(q - goal)) > 0.05


def test_a_stop_the_controller_refuses_is_said_so(setup):
    """A controller that refuses the stop (one without "stop and hold"): the report says so instead
    of claiming the arms were held; they finish the validated transit."""
    cell, scenario, pair = setup
    port = VirtualCell(cell, scenario)
    port.refuse_stop = True
    report, _ = _cancel_in_transit(cell, scenario, pair, port)
    assert report.code is ErrorCode.CANCELED and report.cell_moved
    assert 'was refused by the controller' in report.message and 'arms held' not in report.message, report.message
    assert port.stops == 1 and len(port.rejected) == 1


@pytest.mark.parametrize('cell_clock', [True, False])
def test_a_paused_cell_fires_no_motion_timeout_on_its_own_clock(setup, cell_clock):
    """The cell's clock stops for 10 s mid-transit (a paused simulation; joint_states keep coming,
    the arms frozen): on the cell's clock the time limit waits and the joint action succeeds, its
    motion time the trajectories' own; on wall time it times out, as it must for a cell without one."""
    cell, scenario, pair = setup
    port = VirtualCell(cell, scenario)
    port.cell_clock = cell_clock
    # on wall time the path tolerance would end it first (the arms frozen off the commanded path)
    config = SequencerConfig(execution=ExecutionConfig(time_limit_scaling=1.1, time_limit_margin_s=0.5,
                                                       path_tolerance_rad=0.1 if cell_clock else 0.0))
    seq = _sequencer(cell, config)
    real_send = port.send

    def send_then_pause(trajectory) -> None:
        real_send(trajectory)
        if len(port.sent) == 1:                  # the transit: pause the cell 0.2 s into it, for 10 s
            port.paused = (port.t_s + 0.2, port.t_s + 10.2)
    port.send = send_then_pause
    report = seq.execute(*_ids(scenario, pair), port, Goal())
    if cell_clock:
        assert report.code is ErrorCode.SUCCESSFUL, report.message
        assert port.t_s > 10.2 and [port.world.status[k] for k in pair] == [2, 2]
    else:
        assert report.code is ErrorCode.TIMED_OUT, report.message
        assert 'transit: goal not reached within' in report.message and ' s wall' in report.message



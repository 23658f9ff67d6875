"""The motion oracle: straight and planned motions, synchronous limited trajectories, reasons."""

import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from dual_arm_sim.cell import LEFT, RIGHT
from dual_arm_sim.motion import IDLE, MotionOracle, OracleConfig
from dual_arm_sim.scenario import BoxPose, Scenario, Task

FINE_STEP_RAD = 0.01
Z_TIP_M = 0.09


@pytest.fixture(scope="module")
def oracle(cell, scenario):
    return MotionOracle(cell, scenario, OracleConfig(seed=7))


def blocking_problem(cell):
    """The left arm sweeps across the table in front of the right arm, which reaches into its way."""
    qa = cell.ik_top_down(LEFT, [-0.1, 0.3, Z_TIP_M], 0.0)
    qb = cell.ik_top_down(LEFT, [-0.1, -0.3, Z_TIP_M], 0.0)
    qr = cell.ik_top_down(RIGHT, [-0.05, 0.0, Z_TIP_M], 0.0)
    return np.concatenate([qa, qr]), np.concatenate([qb, qr])


def assert_valid_trajectory(cell, traj, q_start, q_goal, held=(None, None)):
    t, pos, vel = traj.times_s, traj.positions, traj.velocities
    assert traj.joint_names == cell.all_joint_names
    assert t[0] == 0.0 and np.all(np.diff(t) > 0)
    assert pos.shape == vel.shape == (len(t), 12)
    np.testing.assert_allclose(pos[0], q_start, atol=1e-9)
    np.testing.assert_allclose(pos[-1], q_goal, atol=1e-9)
    assert np.all(vel[0] == 0) and np.all(vel[-1] == 0)
    assert traj.duration_s == t[-1]
    # limits, checked numerically on the samples and by finite differences
    assert np.all(np.abs(vel) <= cell.velocity_limits * (1 + 1e-6))
    dt = np.diff(t)[:, None]
    assert np.all(np.abs(np.diff(pos, axis=0)) / dt <= cell.velocity_limits * 1.01)
    assert np.all(np.abs(np.diff(vel, axis=0)) / dt <= cell.acceleration_limits * 1.05)
    # synchronous: every arm with somewhere to go leaves at the first sample and arrives at the
    # last (an arm whose goal is its start may still step aside on a planned path)
    for arm in (LEFT, RIGHT):
        s = slice(6 * arm, 6 * arm + 6)
        if np.allclose(q_start[s], q_goal[s]):
            continue
        assert np.max(np.abs(pos[1, s] - q_start[s])) > 0
        assert np.max(np.abs(pos[-2, s] - q_goal[s])) > 0
    # collision-free when re-checked at a finer resolution than the oracle's
    for a, b in zip(pos[:-1], pos[1:]):
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / FINE_STEP_RAD)))
        for k in range(n + 1):
            assert not cell.in_collision(a + (b - a) * k / n, held)


def test_straight_joint_action_from_home(cell, oracle, scenario):
    i = next(t for t in range(scenario.n) if oracle.reachable(LEFT, t))
    plan = oracle.plan_joint_action(cell.home_q(), i, IDLE)
    assert plan.feasible, plan.reason
    assert plan.reason == ""
    assert not plan.transit.used_planner
    q_grasp = np.concatenate([oracle.pregrasp_q(LEFT, i), cell.home(RIGHT)])
    q_place = np.concatenate([oracle.preplace_q(LEFT, i), cell.home(RIGHT)])
    assert_valid_trajectory(cell, plan.transit.trajectory, cell.home_q(), q_grasp)
    assert_valid_trajectory(cell, plan.transfer.trajectory, q_grasp, q_place,
                            (scenario.tasks[i].size_m, None))
    assert plan.cost_s == pytest.approx(plan.transit.duration_s + plan.transfer.duration_s)
    np.testing.assert_allclose(plan.q_end, q_place)
    home = oracle.plan_return_home(plan.q_end)
    assert home.feasible
    np.testing.assert_allclose(home.trajectory.positions[-1], cell.home_q())


def test_pregrasp_is_above_the_box(cell, oracle, scenario):
    for t in range(scenario.n):
        for arm in (LEFT, RIGHT):
            q = oracle.pregrasp_q(arm, t)
            if q is None:
                continue
            pos, _ = cell.fk(arm, q)
            task = scenario.tasks[t]
            expected = task.pick.xyz() + [0, 0, 0.5 * task.size_m[2] + cell.config.approach_height_m]
            assert np.linalg.norm(pos - expected) <= 1e-3
    np.testing.assert_allclose(oracle.location_q(LEFT, IDLE), cell.home(LEFT))


def test_planner_routes_around_blocking_arm(cell, oracle):
    q_start, q_goal = blocking_problem(cell)
    assert not cell.in_collision(q_start) and not cell.in_collision(q_goal)
    assert not oracle.path_collision_free(np.stack([q_start, q_goal]))   # straight line blocked
    result = oracle.plan_motion(q_start, q_goal)
    assert result.feasible, result.reason
    assert result.used_planner
    assert result.duration_s > 0 and result.planning_time_s > 0
    assert_valid_trajectory(cell, result.trajectory, q_start, q_goal)


def test_timeout_when_budget_is_tiny(cell, scenario):
    tiny = MotionOracle(cell, scenario, OracleConfig(planning_time_s=1e-4, seed=7))
    result = tiny.plan_motion(*blocking_problem(cell))
    assert not result.feasible and result.reason == "timeout"
    assert np.isnan(result.duration_s) and result.trajectory is None and result.used_planner


def test_unknown_planner_is_rejected(cell, scenario):
    with pytest.raises(ValueError, match="planner 'LazyRRTX' is not an OMPL geometric planner"):
        MotionOracle(cell, scenario, OracleConfig(planner="LazyRRTX"))


def test_timeout_when_check_budget_runs_out(cell, scenario):
    # the deterministic budget: the same answer on a loaded or an idle machine
    starved = MotionOracle(cell, scenario, OracleConfig(max_collision_checks=10, seed=7))
    result = starved.plan_motion(*blocking_problem(cell))
    assert not result.feasible and result.reason == "timeout"


def test_start_and_goal_in_collision(cell, oracle):
    clash = np.concatenate([cell.ik_top_down(LEFT, [0, 0, 0.12], 0.0),
                            cell.ik_top_down(RIGHT, [0, 0, 0.12], 0.0)])
    assert oracle.plan_motion(clash, cell.home_q()).reason == "start_in_collision"
    assert oracle.plan_motion(cell.home_q(), clash).reason == "goal_in_collision"


def _scenario(cell, tasks):
    size = tuple(cell.config.box_size_m)
    z = cell.config.table.top_z_m + 0.5 * size[2]
    return Scenario(tasks=tuple(Task(k, BoxPose(*p[0], z, 0.0), BoxPose(*p[1], z, 0.0), size)
                                for k, p in enumerate(tasks)),
                    seed=None, cell_hash=cell.config.config_hash())


def test_cheap_reasons(cell):
    s = _scenario(cell, [((-0.05, 0.25), (-0.05, -0.25)),     # picks 6 cm apart: safety rule
                         ((0.01, 0.25), (0.1, -0.1)),
                         ((-0.28, 0.05), (-0.28, -0.1))])     # near the left base only
    o = MotionOracle(cell, s, OracleConfig(seed=7))
    q = cell.home_q()
    assert not o.safety_ok(0, 1) and o.safety_ok(0, IDLE)
    assert o.plan_joint_action(q, 0, 1).reason == "safety_rule"
    assert o.plan_joint_action(q, 1, 1).reason == "same_task"
    assert o.reachable(LEFT, 2) and not o.reachable(RIGHT, 2)
    plan = o.plan_joint_action(q, IDLE, 2)
    assert not plan.feasible and plan.reason == "ik_failed"  # the right arm has no IK solution for it
    assert plan.transfer is None and np.isnan(plan.cost_s)
    with pytest.raises(ValueError, match="out of range"):
        o.plan_joint_action(q, 3, IDLE)


def test_idle_arm_stays_put(cell, oracle, scenario):
    j = next(t for t in range(scenario.n) if oracle.reachable(RIGHT, t))
    plan = oracle.plan_joint_action(cell.home_q(), IDLE, j)
    assert plan.feasible, plan.reason
    for motion in (plan.transit, plan.transfer):
        if not motion.used_planner:          # on a straight segment the idle arm does not move
            assert np.allclose(motion.trajectory.positions[:, :6], cell.home(LEFT))
    np.testing.assert_allclose(plan.q_end[:6], cell.home(LEFT))


def test_durations_without_trajectories_match(cell, scenario, oracle):
    fast = MotionOracle(cell, scenario, dataclasses.replace(oracle.config, build_trajectories=False))
    i = next(t for t in range(scenario.n) if oracle.reachable(LEFT, t))
    a = oracle.plan_joint_action(cell.home_q(), i, IDLE)
    b = fast.plan_joint_action(cell.home_q(), i, IDLE)
    assert b.feasible and b.transit.trajectory is None
    assert b.cost_s == pytest.approx(a.cost_s, abs=1e-12)


_DETERMINISM_SCRIPT = """
import json, sys, numpy as np
from dual_arm_sim.cell import Cell, LEFT, RIGHT
from dual_arm_sim.motion import MotionOracle, OracleConfig
from dual_arm_sim.scenario import sample_scenario
cell = Cell()
o = MotionOracle(cell, sample_scenario(cell, 2, seed=3), OracleConfig(seed=5))
qa = cell.ik_top_down(LEFT, [-0.1, 0.3, 0.09], 0.0)
qb = cell.ik_top_down(LEFT, [-0.1, -0.3, 0.09], 0.0)
qr = cell.ik_top_down(RIGHT, [-0.05, 0.0, 0.09], 0.0)
if sys.argv[1] == "warm":      # plan something else first: the answer must not change
    o.plan_motion(np.concatenate([qa, qr]), np.concatenate([qb, cell.home(RIGHT)]))
r = o.plan_motion(np.concatenate([qa, qr]), np.concatenate([qb, qr]))
print(json.dumps([r.feasible, r.duration_s, r.trajectory.positions[len(r.trajectory.times_s) // 2].tolist()]))
"""


def test_planner_deterministic_whatever_was_planned_before(cell, scenario):
    q_start, q_goal = blocking_problem(cell)
    oracle = MotionOracle(cell, scenario, OracleConfig(seed=5))
    first = oracle.plan_motion(q_start, q_goal)
    # something else in between: a different query consumes random numbers
    other_goal = np.concatenate([q_goal[:6], cell.home(RIGHT)])
    assert oracle.plan_motion(q_start, other_goal).feasible
    again = MotionOracle(cell, scenario, OracleConfig(seed=5)).plan_motion(q_start, q_goal)
    assert first.used_planner and again.used_planner
    np.testing.assert_array_equal(first.trajectory.positions, again.trajectory.positions)
    other_seed = MotionOracle(cell, scenario, OracleConfig(seed=6)).plan_motion(q_start, q_goal)
    assert other_seed.feasible
    assert not np.array_equal(other_seed.trajectory.positions, first.trajectory.positions)


@pytest.mark.slow
def test_planner_deterministic_by_seed_across_processes():
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    outputs = []
    for history in ("cold", "warm"):
        run = subprocess.run([sys.executable, "-c", _DETERMINISM_SCRIPT, history],
                             capture_output=True, text=True, env=env, timeout=120, check=True)
        outputs.append(run.stdout.strip().splitlines()[-1])
        assert "nanobind: leaked" not in run.stderr and "Error" not in run.stderr
    first = json.loads(outputs[0])
    assert first[0] is True
    assert outputs[0] == outputs[1]

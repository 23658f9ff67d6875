"""Benchmark of the simulator cores: collision queries, oracle throughput, interference.

Prints one table (markdown) with:
- collision queries per second (two arms, with and without held boxes);
- oracle joint-action evaluations per second, split into straight-line and OMPL cases;
- on --n-actions random joint actions from random scenarios: feasibility share, interference
  share (the straight joint-space transit or transfer collides arm-with-arm), median and 95th
  percentile planning time.

Random joint actions: a scenario of --n-tasks tasks (fresh seed every --actions-per-scenario
actions), each arm at a random location (home or the pre-place of a task it can reach), and a
random action (i, j) over tasks and idle, not both idle, not the same task twice.

    python bench/bench_sim.py --n-actions 1000      # `make bench` runs it with --quick
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

try:
    import dual_arm_sim  # noqa: F401  (installed, or on PYTHONPATH)
except ImportError:      # run from a source checkout without the workspace built
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src",
                                    "dual_arm_sim"))

from dual_arm_sim.cell import LEFT, RIGHT, Cell, load_cell_config
from dual_arm_sim.motion import IDLE, MotionOracle, OracleConfig
from dual_arm_sim.scenario import sample_scenario


@dataclass
class ActionRecord:
    """What one random joint action did."""

    feasible: bool
    reason: str
    used_planner: bool
    planning_time_s: float
    cpu_time_s: float            # process CPU time of the evaluation (the machine may be shared)
    both_moving: bool            # both arms took reachable tasks
    arm_arm_straight: bool       # a straight segment of the action collides arm-with-arm
    goal_collides: bool          # ... because a goal configuration itself collides


@dataclass
class BenchArgs:
    """Command-line settings (see --help)."""

    n_actions: int = 1000
    n_tasks: int = 10
    actions_per_scenario: int = 50
    collision_queries: int = 5000
    planning_time_s: float = OracleConfig.planning_time_s
    max_collision_checks: int = OracleConfig.max_collision_checks
    seed: int = 0
    cell_config: str | None = None
    reach_grid: int = 11


def parse_args(argv: list[str] | None = None) -> BenchArgs:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--n-actions", type=int, default=1000, help="random joint actions to evaluate")
    p.add_argument("--n-tasks", type=int, default=10, help="tasks per random scenario")
    p.add_argument("--actions-per-scenario", type=int, default=50)
    p.add_argument("--collision-queries", type=int, default=5000)
    p.add_argument("--planning-time-s", type=float, default=OracleConfig.planning_time_s,
                   help="OMPL wall-clock cap per motion")
    p.add_argument("--max-collision-checks", type=int, default=OracleConfig.max_collision_checks,
                   help="OMPL budget per motion in collision checks (deterministic)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cell-config", default=None, help="cell YAML (default: the package's)")
    p.add_argument("--reach-grid", type=int, default=11,
                   help="grid points per side of the box region for the reachability shares")
    p.add_argument("--quick", action="store_true",
                   help="a short run for `make bench`: 100 actions, 2,000 queries, a 7x7 grid")
    a = p.parse_args(argv)
    if a.quick:
        a.n_actions, a.collision_queries, a.reach_grid = 100, 2000, 7
    return BenchArgs(a.n_actions, a.n_tasks, a.actions_per_scenario, a.collision_queries,
                     a.planning_time_s, a.max_collision_checks, a.seed, a.cell_config,
                     a.reach_grid)


def _arm_arm_pair(a: str, b: str) -> bool:
    """colliding_pairs names: 'left_3', 'right_box-1', 'table-1'."""
    sides = {name.split("_")[0] for name in (a, b)}
    return sides == {"left", "right"}


def straight_collides_arm_arm(cell: Cell, oracle: MotionOracle, qa: np.ndarray, qb: np.ndarray,
                              held) -> bool:
    """Does the straight segment qa->qb (endpoints included) hit arm-with-arm (boxes count)?"""
    n = max(1, int(math.ceil(float(np.max(np.abs(qb - qa))) / oracle.config.check_resolution_rad)))
    for k in range(n + 1):
        q = qa + (qb - qa) * (k / n)
        if cell.check_collision(q, held) and any(_arm_arm_pair(a, b) for a, b in
                                                 cell.colliding_pairs(q, held)):
            return True
    return False


def bench_collision_queries(cell: Cell, oracle: MotionOracle, n: int,
                            rng) -> dict[str, tuple[float, float]]:
    """Queries/s at configurations along task-to-task segments (where the planner spends them)."""
    tasks = [t for t in range(oracle.n) if oracle.reachable(LEFT, t) and oracle.reachable(RIGHT, t)]
    tasks = tasks or [IDLE]
    qs = []
    for _ in range(n):
        ql = oracle.location_q(LEFT, int(rng.choice(tasks)))
        qr = oracle.location_q(RIGHT, int(rng.choice(tasks)))
        q0, q1 = np.concatenate([ql, cell.home(RIGHT)]), np.concatenate([cell.home(LEFT), qr])
        qs.append(q0 + rng.uniform() * (q1 - q0))
    out = {}
    box = tuple(cell.config.box_size_m)
    for label, held in (("no boxes", (None, None)), ("two held boxes", (box, box))):
        t0, cpu0 = time.perf_counter(), time.process_time()
        for q in qs:
            cell.check_collision(q, held)
        out[label] = (n / (time.perf_counter() - t0), n / (time.process_time() - cpu0))
    return out


def reachability_shares(cell: Cell, n_side: int, rng) -> tuple[float, float]:
    """Shares of a grid over the box region where both arms / at least one arm can pick a box."""
    r = cell.config.box_region
    size = tuple(cell.config.box_size_m)
    z = cell.config.table.top_z_m + 0.5 * size[2]
    both = anyone = 0
    for x in np.linspace(r.x_min, r.x_max, n_side):
        for y in np.linspace(r.y_min, r.y_max, n_side):
            yaw = float(rng.uniform(-math.pi, math.pi))
            ok = [cell.approach_q(arm, (x, y, z), yaw, size, True)[0] is not None
                  for arm in (LEFT, RIGHT)]
            both += all(ok)
            anyone += any(ok)
    return both / n_side ** 2, anyone / n_side ** 2


def random_location(oracle: MotionOracle, arm: int, rng) -> int:
    choices = [IDLE] + [t for t in range(oracle.n) if oracle.reachable(arm, t)]
    return int(rng.choice(choices))


def random_action(n: int, rng) -> tuple[int, int]:
    while True:
        i, j = (int(v) - 1 for v in rng.integers(0, n + 1, 2))   # -1 = IDLE
        if (i, j) != (IDLE, IDLE) and (i != j or i == IDLE):
            return i, j


def random_state(cell: Cell, oracle: MotionOracle, rng, tries: int = 50) -> np.ndarray:
    """Both arms at random locations, collision-free (a rearrangement only reaches such states)."""
    for _ in range(tries):
        q = np.concatenate([oracle.location_q(LEFT, random_location(oracle, LEFT, rng)),
                            oracle.location_q(RIGHT, random_location(oracle, RIGHT, rng))])
        if not cell.check_collision(q):
            return q
    return cell.home_q()


def evaluate_action(cell: Cell, oracle: MotionOracle, rng) -> ActionRecord:
    q = random_state(cell, oracle, rng)
    i, j = random_action(oracle.n, rng)
    cpu0 = time.process_time()
    plan = oracle.plan_joint_action(q, i, j)
    cpu_s = time.process_time() - cpu0
    motions = [m for m in (plan.transit, plan.transfer) if m is not None]
    both = (i != IDLE and j != IDLE and oracle.reachable(LEFT, i) and oracle.reachable(RIGHT, j)
            and oracle.safety_ok(i, j))
    arm_arm = goal_collides = False
    if both:
        q_grasp, q_place = oracle.joint_action_targets(q, i, j)
        held = (oracle.scenario.tasks[i].size_m, oracle.scenario.tasks[j].size_m)
        arm_arm = (straight_collides_arm_arm(cell, oracle, q, q_grasp, (None, None))
                   or straight_collides_arm_arm(cell, oracle, q_grasp, q_place, held))
        goal_collides = cell.check_collision(q_grasp) or cell.check_collision(q_place, held)
    return ActionRecord(plan.feasible, plan.reason, any(m.used_planner for m in motions),
                        sum(m.planning_time_s for m in motions), cpu_s, both, arm_arm,
                        goal_collides)


def run(args: BenchArgs) -> list[tuple[str, str]]:
    cell = Cell(load_cell_config(args.cell_config))
    rng = np.random.default_rng(args.seed)
    reach = reachability_shares(cell, args.reach_grid, rng)
    config = OracleConfig(planning_time_s=args.planning_time_s,
                          max_collision_checks=args.max_collision_checks, seed=args.seed + 1,
                          build_trajectories=False)
    records: list[ActionRecord] = []
    collision_rates: dict[str, tuple[float, float]] = {}
    scenario_index = 0
    while len(records) < args.n_actions:
        scenario = sample_scenario(cell, args.n_tasks, seed=args.seed * 100_000 + scenario_index)
        scenario_index += 1
        oracle = MotionOracle(cell, scenario, config)
        for t in range(scenario.n):          # IK is cached per oracle; keep it out of the timings
            oracle.reachable(LEFT, t), oracle.reachable(RIGHT, t)
        if not collision_rates:
            collision_rates = bench_collision_queries(cell, oracle, args.collision_queries, rng)
        for _ in range(min(args.actions_per_scenario, args.n_actions - len(records))):
            records.append(evaluate_action(cell, oracle, rng))
        print(f"\r{len(records)}/{args.n_actions} joint actions", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    return table_rows(records, collision_rates, reach, args)


def _rate(records: list[ActionRecord]) -> str:
    wall = sum(r.planning_time_s for r in records)
    cpu = sum(r.cpu_time_s for r in records)
    if not records or wall <= 0 or cpu <= 0:
        return "n/a"
    return f"{len(records) / wall:.1f} wall, {len(records) / cpu:.1f} per CPU-s ({len(records)} actions)"


def table_rows(records: list[ActionRecord], collision_rates: dict[str, tuple[float, float]],
               reach: tuple[float, float], args: BenchArgs) -> list[tuple[str, str]]:
    times = np.array([r.planning_time_s for r in records])
    cpu = np.array([r.cpu_time_s for r in records])
    planned = [r for r in records if r.reason not in ("safety_rule", "same_task", "unreachable",
                                                      "ik_failed")]
    planned_times = np.array([r.planning_time_s for r in planned])
    straight = [r for r in planned if not r.used_planner]
    ompl = [r for r in planned if r.used_planner]
    both = [r for r in records if r.both_moving]
    reasons: dict[str, int] = {}
    for r in records:
        reasons[r.reason or "feasible"] = reasons.get(r.reason or "feasible", 0) + 1
    rows = [(f"collision queries/s ({k})", f"{wall:,.0f} wall, {cpu:,.0f} per CPU-s")
            for k, (wall, cpu) in collision_rates.items()]
    rows += [
        ("joint-action evaluations/s, straight line", _rate(straight)),
        ("joint-action evaluations/s, OMPL", _rate(ompl)),
        ("box region reachable by both arms / by at least one",
         f"{reach[0]:.2f} / {reach[1]:.2f} (pre-place IK on a {args.reach_grid}x{args.reach_grid} grid)"),
        ("joint actions evaluated", f"{len(records)} (scenarios of n = {args.n_tasks})"),
        ("feasibility share", f"{np.mean([r.feasible for r in records]):.3f}"),
        ("interference share (all actions)", f"{np.mean([r.arm_arm_straight for r in records]):.3f}"),
        ("interference share (both arms take reachable tasks)",
         f"{np.mean([r.arm_arm_straight for r in both]):.3f} of {len(both)}" if both else "n/a"),
        ("  of which a goal configuration collides",
         f"{np.mean([r.goal_collides for r in both]):.3f}" if both else "n/a"),
        ("OMPL used (share of actions)", f"{np.mean([r.used_planner for r in records]):.3f}"),
        ("planning time median (s)", f"{np.median(times):.4f}"),
        ("planning time p95 (s)", f"{np.percentile(times, 95):.4f}"),
        ("CPU time median / p95 (s)", f"{np.median(cpu):.4f} / {np.percentile(cpu, 95):.4f}"),
        ("planning time median / p95, actions past the cheap checks (s)",
         f"{np.median(planned_times):.4f} / {np.percentile(planned_times, 95):.4f}"
         if planned else "n/a"),
        ("outcomes", ", ".join(f"{k}: {v}" for k, v in sorted(reasons.items()))),
    ]
    return rows


def print_table(rows: list[tuple[str, str]]) -> None:
    width = max(len(k) for k, _ in rows)
    print(f"| {'metric'.ljust(width)} | value |")
    print(f"|{'-' * (width + 2)}|-------|")
    for k, v in rows:
        print(f"| {k.ljust(width)} | {v} |")


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    print(f"bench_sim: collision queries, oracle throughput and interference on {args.n_actions} "
          f"random joint actions (full version: python bench/bench_sim.py --n-actions 1000)")
    print_table(run(args))


if __name__ == "__main__":
    main()

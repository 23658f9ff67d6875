"""The deployed path against the in-process one: the same method on the same scenario, same run.

    python bench/bench_node_path.py [--quick] [--n 10 20 40] [--instances 3] [--methods ...]
                                    [--rearrange-n 10 20 40] [--time-scale 4] [--planning-budget work]

Brings the suite up on a DDS domain of its own (bringup: simulator, cost_predictor, executor,
scheduler as separate processes), loads benchmark scenarios (`benchmarks/table1_nNN.json`) into the simulator with
`simulator/load_scenario`, and for each one:

- `dual_arm/plan` with each method, timed by the caller (round trips to the cost predictor
  included), against the in-process plan of the same method on the same scenario: the predictor
  in this process, `inference.table_cost_model` + `run_planning` with the node's budget, built from
  the same workspace state message. The scenario's IK is prepared before the first plan on both
  sides (the cost_predictor node does it when the scenario appears on workspace/state; a plan sent
  while it is still at it waits, and that wait counts). The first plan on a scenario builds its
  cost model (tables, then transit answers on demand) and is marked cold; the later plans and the
  rearrangement reuse it, on both sides, as the scheduler keeps the models of its latest scenarios
  (`SchedulerNode.table_model`). On both sides a plan's budgets count from the request (the
  scheduler's `on_plan`: `run_planning(started_s=...)`), so a cold plan's wait for its tables comes
  out of its search time, not on top of it.
- a full `dual_arm/rearrange` (the executor and simulator move the boxes) against `run_online`
  in-process with the motion-planning oracle as the executor (what `dual-arm-eval` runs): planning
  time of the online loop, the first plan's predicted cost and the executed cost on both sides
  (the simulator's is measured on the cell clock while following: higher than the oracle's when a
  loaded machine lags behind the time scale).

Prints one line per plan and per rearrangement, then the summary against the targets of issue 13:
equal plan costs, node planning time <= 1.2 x in-process, first portfolio+ls plan at n = 40 <= 2 s
through the node. `--quick` (what `make bench` runs): one instance at n = 10 and 40, methods
portfolio+ls and matching, one rearrangement at n = 10. `--planning-budget work` runs both sides
on fixed amounts of search (the scheduler's `planning_budget:=work`, `methods/budget.py`): the
plans must then be equal for every method, the searching ones too, and the times say what that
amount of search costs on each path.
"""
from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

PLANNING_TIME_LIMIT_S = 60.0   # the scheduler's default planning_time_limit_s
MAX_STEP_BACKS = 20            # the scheduler's default max_step_backs
EXACT_MAX_N = 16               # exact search beyond this n is left out, as in dual-arm-eval


@dataclass
class Row:
    kind: str
    n: int
    index: int
    method: str
    node_s: float
    local_s: float
    node_cost_s: float
    local_cost_s: float
    cold: bool

    @property
    def same_cost(self) -> bool:
        """Equal to float noise: a rearrangement's oracle-measured costs are sums over the executed
        trajectories, which two processes round differently in the last bits."""
        return math.isclose(self.node_cost_s, self.local_cost_s, rel_tol=1e-9, abs_tol=1e-6)

    @property
    def ratio(self) -> float:
        return self.node_s / self.local_s if self.local_s > 0 else float('inf')

    def line(self) -> str:
        same = 'equal' if self.same_cost else f'DIFFER by {self.node_cost_s - self.local_cost_s:+.4f} s'
        return (f'{self.kind:9s} n={self.n:2d} #{self.index} {self.method:13s}{" (cold)" if self.cold else "       "} '
                f'node {self.node_s:6.3f} s  in-process {self.local_s:6.3f} s  ratio {self.ratio:5.2f}  '
                f'cost node {self.node_cost_s:7.3f} s  in-process {self.local_cost_s:7.3f} s  {same}')


class Client:
    """The benchmark's cell controller: plan and rearrange calls, scenario loading, the live state."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        from dual_arm_msgs.action import Rearrange
        from dual_arm_msgs.msg import WorkspaceState
        from dual_arm_msgs.srv import LoadScenario, PlanSchedule
        from dual_arm_scheduler.ros.action_client import RaceFreeActionClient

        from rclpy.signals import SignalHandlerOptions

        rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)  # Ctrl-C stops the benchmark
        self.node = Node('bench_node_path')
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.states: list = []
        self.node.create_subscription(WorkspaceState, 'workspace/state', self.states.append, latched)
        self.plan_client = self.node.create_client(PlanSchedule, 'dual_arm/plan')
        self.load_client = self.node.create_client(LoadScenario, 'simulator/load_scenario')
        self.rearrange_client = RaceFreeActionClient(self.node, Rearrange, 'dual_arm/rearrange')
        self.resume()

    def resume(self) -> None:
        """Spin the client node (on a fresh executor after `pause`)."""
        from rclpy.executors import MultiThreadedExecutor

        self.executor = MultiThreadedExecutor(num_threads=2)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def pause(self) -> None:
        """Stop spinning while the in-process side is timed: its threads must not share the GIL
        with an executor (nothing is received meanwhile; the latched state is not needed then)."""
        self.executor.shutdown(timeout_sec=2.0)
        self.thread.join(timeout=5.0)

    def wait_until(self, predicate, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                raise RuntimeError(f'{what} did not happen within {timeout_s:.0f} s')
            time.sleep(0.01)

    def result(self, future, timeout_s: float, what: str):
        """The future's result, taken the moment it is done (a polling sleep would add up to its
        period to every timed round trip)."""
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        if not done.wait(timeout=timeout_s):
            raise RuntimeError(f'{what} did not happen within {timeout_s:.0f} s')
        return future.result()

    def wait_for_suite(self, timeout_s: float = 180.0) -> None:
        for client, what in ((self.plan_client, 'dual_arm/plan'), (self.load_client, 'simulator/load_scenario')):
            if not client.wait_for_service(timeout_sec=timeout_s):
                raise RuntimeError(f'{what} never came up')
        if not self.rearrange_client.wait_for_server(timeout_sec=timeout_s):
            raise RuntimeError('dual_arm/rearrange never came up')

    def load(self, scenario_file: Path, task_ids: list[int]):
        from dual_arm_msgs.msg import ObjectTask
        from dual_arm_msgs.srv import LoadScenario

        seen = len(self.states)
        response = self.result(self.load_client.call_async(LoadScenario.Request(scenario_file=str(scenario_file))),
                               60.0, 'load_scenario')
        if not response.success:
            raise RuntimeError(f'load_scenario: {response.message}')
        fresh = lambda: len(self.states) > seen and [t.id for t in self.states[-1].tasks] == task_ids and all(  # noqa: E731
            t.status == ObjectTask.PENDING for t in self.states[-1].tasks)
        self.wait_until(fresh, 30.0, 'the loaded scenario on workspace/state')
        return self.states[-1]

    def plan(self, method: str):
        from dual_arm_msgs.srv import PlanSchedule

        t0 = time.perf_counter()
        response = self.result(self.plan_client.call_async(PlanSchedule.Request(method=method)), 300.0, 'dual_arm/plan')
        return response, time.perf_counter() - t0

    def rearrange(self, method: str):
        from dual_arm_msgs.action import Rearrange

        handle = self.result(self.rearrange_client.send_goal_async(Rearrange.Goal(method=method)), 30.0, 'goal')
        if not handle.accepted:
            raise RuntimeError('rearrange goal rejected')
        return self.result(handle.get_result_async(), 1800.0, 'dual_arm/rearrange').result

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown()


class InProcess:
    """The same method on the same scenario in this process (the path `dual-arm-eval` measures)."""

    def __init__(self, planning_budget: str = 'time', endpoint_checks: bool = True) -> None:
        from dual_arm_scheduler.learning.predictor.inference import CostPredictor
        from dual_arm_scheduler.methods import budget_of
        from dual_arm_scheduler.paths import shipped_model
        from dual_arm_sim.cell import Cell

        self.budget = budget_of(planning_budget)     # the scheduler's planning_budget, same value
        self.endpoint_checks = endpoint_checks       # the cost_predictor's endpoint_checks, same value
        self.cell = Cell()
        self.predictor = CostPredictor.load(shipped_model('cost_predictor.pt'), threads=1)  # as the node

    def scenario(self, state) -> None:
        """A new scenario: its IK and instance, untimed, as the cost_predictor node prepares them
        when the scenario appears on workspace/state (`prepare_from_workspace_state`)."""
        from dual_arm_scheduler.core.problem import RearrangementInstance
        from dual_arm_scheduler.ros.conversions import snapshot_from_workspace_state
        from dual_arm_sim.motion import MotionOracle

        self.scene = snapshot_from_workspace_state(state).scenario(self.cell.config.config_hash())
        self.oracle = MotionOracle(self.cell, self.scene)
        self.instance = RearrangementInstance.from_scenario(self.scene, self.cell, self.oracle)
        self.kept = None

    def _model(self):
        """The scenario's model, built by its first plan and kept, as the scheduler does."""
        from dual_arm_scheduler.learning.predictor.inference import PredictedCostModel, table_cost_model

        if self.kept is None:
            from dual_arm_scheduler.learning.predictor.endpoints import EndpointChecks

            model = PredictedCostModel.from_oracle(self.predictor, self.oracle, self.scene,
                                                   checks=EndpointChecks(enabled=self.endpoint_checks))
            self.kept = table_cost_model(model, self.instance)
        return self.kept

    def plan(self, method: str):
        from dual_arm_scheduler.core.planning import PlanningConfig, run_planning
        from dual_arm_scheduler.methods import make_allocator

        t0 = time.perf_counter()   # as the scheduler's on_plan: building the model is a wait
        model = self._model()
        plan = run_planning(self.instance, model, make_allocator(method, '', self.budget),
                            config=PlanningConfig(time_limit_s=PLANNING_TIME_LIMIT_S), started_s=t0)
        return plan, time.perf_counter() - t0

    def rearrange(self, method: str):
        from dual_arm_scheduler.core.online import OnlineConfig, run_online
        from dual_arm_scheduler.core.planning import OracleExecutor
        from dual_arm_scheduler.methods import make_allocator

        model = self._model()
        return run_online(self.instance, model, make_allocator(method, '', self.budget), OracleExecutor(self.instance, self.oracle),
                          OnlineConfig.from_limits(MAX_STEP_BACKS, PLANNING_TIME_LIMIT_S))


def start_bringup(out: Path, time_scale: float, planning_budget: str = 'time',
                  endpoint_checks: bool = True) -> subprocess.Popen:
    from dual_arm_scheduler.paths import package_data_dir

    params = yaml.safe_load((package_data_dir('config') / 'suite.yaml').read_text())
    params['/**/simulator']['ros__parameters'].update(n_tasks=3, seed=0, time_scale=time_scale)
    params['/**/scheduler']['ros__parameters'].update(planning_budget=planning_budget)
    params.setdefault('/**/cost_predictor', {}).setdefault('ros__parameters', {})['endpoint_checks'] = endpoint_checks
    params_file = out / 'params.yaml'
    params_file.write_text(yaml.safe_dump(params))
    log = open(out / 'bringup.log', 'wb')
    return subprocess.Popen([sys.executable, '-m', 'dual_arm_scheduler.ros.bringup', '--ros-args',
                             '-p', f'params_file:={params_file}', '-p', 'record:=false'],
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def stop_bringup(bringup: subprocess.Popen) -> None:
    if bringup.poll() is None:
        os.killpg(bringup.pid, signal.SIGINT)
        try:
            bringup.wait(timeout=30.0)
        except subprocess.TimeoutExpired:
            os.killpg(bringup.pid, signal.SIGKILL)
            bringup.wait()


def scenario_files(n: int, count: int, out: Path) -> list[tuple[Path, list[int]]]:
    from dual_arm_scheduler.tools import evaluation
    from dual_arm_sim.scenario import save_scenario, scenario_from_dict

    files = []
    for k, data in enumerate(evaluation.load_set(evaluation.set_path(evaluation.default_sets_dir(), n))[:count]):
        scenario = scenario_from_dict(data)
        path = out / f'n{n:02d}_{k}.json'
        save_scenario(scenario, path)
        files.append((path, [t.id for t in scenario.tasks]))
    return files


def run(args: argparse.Namespace, out: Path) -> list[Row]:
    client, local = Client(), InProcess(args.planning_budget, not args.no_endpoint_checks)
    rows: list[Row] = []
    try:
        client.wait_for_suite()
        for n in sorted(set(args.n) | set(args.rearrange_n)):
            for k, (path, ids) in enumerate(scenario_files(n, args.instances, out)):
                state = client.load(path, ids)
                local.scenario(state)
                for m, method in enumerate(args.methods if n in args.n else ()):
                    if method.partition('+')[0] == 'exact' and n > EXACT_MAX_N:
                        continue
                    response, node_s = client.plan(method)
                    client.pause()
                    plan, local_s = local.plan(method)
                    client.resume()
                    if not response.success or not plan.success:
                        print(f'plan      n={n:2d} #{k} {method}: node {response.success} ({response.message}), '
                              f'in-process {plan.success} ({plan.reason})', flush=True)
                        continue
                    rows.append(Row('plan', n, k, method, node_s, local_s, response.schedule.predicted_cost,
                                    plan.predicted_cost_s, m == 0))
                    print(rows[-1].line(), flush=True)
                if n in args.rearrange_n and k == 0:
                    method = args.methods[0]
                    result = client.rearrange(method)
                    client.pause()
                    online = local.rearrange(method)
                    client.resume()
                    rows.append(Row('rearrange', n, k, method, result.executed.planning_time, online.planning_time_s,
                                    result.total_cost, online.total_cost_s, False))
                    print(rows[-1].line() + f'  (predicted: node {result.executed.predicted_cost:.3f} s, in-process '
                          f'{online.predicted_cost_s:.3f} s; node: {result.message or "ok"}, {result.step_backs} '
                          f'step-backs; in-process: {online.reason or "ok"}, {online.step_backs})', flush=True)
    finally:
        client.close()
    return rows


def summary(rows: list[Row]) -> None:
    plans = [r for r in rows if r.kind == 'plan']
    if not plans:
        print('no plans compared')
        return
    equal = sum(r.same_cost for r in plans)
    print(f'\nplans with equal costs: {equal} of {len(plans)} (target: all)')
    for cold in (True, False):
        some = [r for r in plans if r.cold == cold]
        if some:
            total_node, total_local = sum(r.node_s for r in some), sum(r.local_s for r in some)
            print(f'{"cold" if cold else "warm"} plans: node / in-process planning time = '
                  f'{total_node / total_local:.2f} (sum {total_node:.2f} s / {total_local:.2f} s; '
                  f'worst {max(r.ratio for r in some):.2f}; target <= 1.2)')
    firsts = [r for r in plans if r.n == 40 and r.method == 'portfolio+ls' and r.cold]
    for r in firsts:
        print(f'first portfolio+ls plan at n = 40 (#{r.index}): {r.node_s:.2f} s through the node '
              f'(in-process {r.local_s:.2f} s; target <= 2 s)')


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--quick', action='store_true', help='n = 10 and 40, one instance, one rearrangement')
    p.add_argument('--n', type=int, nargs='+', default=[10, 20, 40], help='plan on these benchmark sets')
    p.add_argument('--instances', type=int, default=3, help='first K scenarios of each set')
    p.add_argument('--methods', nargs='+', default=['portfolio+ls', 'matching', 'greedy', 'exact'],
                   help='the first is cold on each scenario, and the one the rearrangements use')
    p.add_argument('--rearrange-n', type=int, nargs='*', default=[10, 20, 40], help='one full rearrangement per set')
    p.add_argument('--time-scale', type=float, default=4.0,
                   help='cell seconds per wall second (a loaded machine lags at high scales: measured costs grow)')
    from dual_arm_scheduler.methods.budget import BUDGET_MODES

    p.add_argument('--planning-budget', choices=BUDGET_MODES, default='time',
                   help="both sides' searches on wall-clock budgets (the suite's default) or on fixed amounts")
    p.add_argument('--no-endpoint-checks', action='store_true',
                   help="both sides' predicted costs without the exact start/goal collision checks")
    args = p.parse_args(argv)
    if args.quick:
        args.n, args.instances, args.methods, args.rearrange_n = [10, 40], 1, ['portfolio+ls', 'matching'], [10]
    if args.instances < 1 or args.time_scale <= 0:
        p.error('--instances must be >= 1 and --time-scale > 0')
    from domain_coordinator import domain_id

    # its own DDS domain on localhost: another suite on this machine must not answer its calls
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    with domain_id() as domain, tempfile.TemporaryDirectory(prefix='bench_node_path_') as tmp:
        os.environ['ROS_DOMAIN_ID'] = str(domain)
        out = Path(tmp)
        bringup = start_bringup(out, args.time_scale, args.planning_budget, not args.no_endpoint_checks)
        try:
            rows = run(args, out)
        except RuntimeError as error:
            print(f'bench_node_path: {error} (bringup log follows)\n{(out / "bringup.log").read_text()[-3000:]}')
            return 1
        finally:
            stop_bringup(bringup)
    summary(rows)
    return 0


if __name__ == '__main__':
    sys.exit(main())

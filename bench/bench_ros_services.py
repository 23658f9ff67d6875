"""Round-trip latency of cost_predictor/predict_costs over DDS, against the same call in-process.

    python bench/bench_ros_services.py [--quick] [--n 40] [--calls 300] [--model PATH]

Both inference precisions are timed (float32, and bfloat16 where the CPU has it natively: the
node's default 'auto'), each in-process and over DDS, so their ratio comes from the same run.
Starts the cost_predictor node as a child process (its own ROS_DOMAIN_ID, localhost discovery),
sends the same n-task WorkspaceState `--calls` times, and prints p50 / p99 of the round trip next to
the in-process matrix computation, so the DDS + message-conversion overhead shows as a ratio on
the same machine in the same run. Target (issue 4): p99 <= 20 ms at n = 40 on a 2-core machine.
Then predict_cost_tables' round trip for one location pair, with the whole state against with the
scenario key (what the scheduler sends once it has one), interleaved on one node.
"""
from __future__ import annotations

import argparse
import gc
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE.parent / 'tests' / 'ros')]


def percentile_ms(samples_s: list[float], q: float) -> float:
    return 1e3 * float(np.percentile(samples_s, q))


def in_process_latency(state, model_path: str, calls: int, precision: str) -> list[float]:
    from dual_arm_scheduler.ros.conversions import snapshot_from_workspace_state
    from dual_arm_scheduler.learning.predictor.inference import CostPredictor, PredictedCostModel
    from dual_arm_sim.cell import Cell
    from dual_arm_sim.motion import MotionOracle

    cell = Cell()
    snapshot = snapshot_from_workspace_state(state)
    scenario = snapshot.scenario(cell.config.config_hash())
    model = PredictedCostModel.from_oracle(CostPredictor.load(model_path, threads=1, precision=precision),
                                           MotionOracle(cell, scenario), scenario)
    q = snapshot.configuration(cell.all_joint_names)
    done = np.zeros(snapshot.n, bool)
    samples = []
    for _ in range(calls):
        t0 = time.perf_counter()
        model.matrices(q, done)
        samples.append(time.perf_counter() - t0)
    cell.close()
    return samples


def dds_latency(state, model_path: str, calls: int, precision: str) -> list[float]:
    import rclpy
    from rclpy.node import Node

    from dual_arm_msgs.srv import PredictCosts

    child = subprocess.Popen(
        [sys.executable, '-m', 'dual_arm_scheduler.ros.cost_predictor', '--ros-args',
         '-p', f'model_path:={model_path}', '-p', 'max_tasks:=60', '-p', f'precision:={precision}'],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    rclpy.init()
    node = Node('bench_predict_costs')
    client = node.create_client(PredictCosts, 'cost_predictor/predict_costs')
    try:
        if not client.wait_for_service(timeout_sec=60.0):
            raise RuntimeError('cost_predictor did not come up within 60 s')
        request = PredictCosts.Request(state=state)
        gc.freeze()  # this process's startup objects (torch, the in-process model) out of the GC's way
        samples = []
        for k in range(calls + 5):
            t0 = time.perf_counter()
            future = client.call_async(request)
            rclpy.spin_until_future_complete(node, future, timeout_sec=10.0)
            if not future.done() or not future.result().success:
                raise RuntimeError(f'call {k} failed: {future.result().message if future.done() else "timeout"}')
            if k >= 5:  # the first calls pay for IK and warm-up
                samples.append(time.perf_counter() - t0)
        return samples
    finally:
        gc.unfreeze()  # frozen objects are not freed at exit (nanobind then reports them as leaks)
        node.destroy_node()
        rclpy.try_shutdown()
        os.killpg(child.pid, signal.SIGINT)
        child.wait(timeout=20)


def tables_latency(state, model_path: str, calls: int) -> tuple[list[float], list[float]]:
    """Round trips of cost_predictor/predict_cost_tables for one location pair's transit matrix,
    the request carrying the whole state or the scenario key of an earlier answer (what the
    scheduler sends after its first request), interleaved on one node."""
    import rclpy
    from rclpy.node import Node

    from dual_arm_msgs.srv import PredictCostTables

    child = subprocess.Popen(
        [sys.executable, '-m', 'dual_arm_scheduler.ros.cost_predictor', '--ros-args', '-p', 'max_tasks:=60',
         '-p', f'model_path:={model_path}'], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    rclpy.init()
    node = Node('bench_predict_cost_tables')
    client = node.create_client(PredictCostTables, 'cost_predictor/predict_cost_tables')

    def call(request) -> tuple[float, object]:
        t0 = time.perf_counter()
        future = client.call_async(request)
        rclpy.spin_until_future_complete(node, future, timeout_sec=10.0)
        if not future.done() or not future.result().success:
            raise RuntimeError(f'tables request failed: {future.result().message if future.done() else "timeout"}')
        return time.perf_counter() - t0, future.result()
    try:
        if not client.wait_for_service(timeout_sec=60.0):
            raise RuntimeError('cost_predictor did not come up within 60 s')
        key = call(PredictCostTables.Request(state=state, include_scenario=True))[1].scenario_key
        pair = dict(pair_left=np.array([0], np.int32), pair_right=np.array([-1], np.int32))
        with_state, with_key = [], []
        for k in range(calls + 5):
            t_state = call(PredictCostTables.Request(state=state, **pair))[0]
            t_key = call(PredictCostTables.Request(scenario_key=key, **pair))[0]
            if k >= 5:
                with_state.append(t_state)
                with_key.append(t_key)
        return with_state, with_key
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        os.killpg(child.pid, signal.SIGINT)
        child.wait(timeout=20)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='100 calls instead of --calls')
    parser.add_argument('--n', type=int, default=40, help='tasks in the workspace state')
    parser.add_argument('--calls', type=int, default=300)
    parser.add_argument('--model', default='', help="checkpoint ('' = the shipped one)")
    args = parser.parse_args()
    from domain_coordinator import domain_id

    from dual_arm_scheduler.paths import shipped_model
    from suite_helpers import scenario_state

    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    calls = 100 if args.quick else args.calls
    model_path = args.model or str(shipped_model('cost_predictor.pt'))
    state, _ = scenario_state(args.n, seed=11)
    from dual_arm_scheduler.learning.predictor.inference import available_precisions, resolve_precision

    precisions = available_precisions()
    rows = {}
    with domain_id() as domain:
        os.environ['ROS_DOMAIN_ID'] = str(domain)
        for precision in precisions:
            rows[precision] = (in_process_latency(state, model_path, calls, precision),
                               dds_latency(state, model_path, calls, precision))
    print(f'cost matrix latency, n = {args.n} ({calls} calls, 1 torch thread); the node default '
          f"'auto' = {resolve_precision('auto')} on this CPU")
    print(f"{'':40s}{'p50 [ms]':>10s}{'p99 [ms]':>10s}")
    for precision, (local, remote) in rows.items():
        print(f"{'in-process matrices(), ' + precision:40s}{percentile_ms(local, 50):10.2f}{percentile_ms(local, 99):10.2f}")
        print(f"{'service round trip (DDS), ' + precision:40s}{percentile_ms(remote, 50):10.2f}"
              f"{percentile_ms(remote, 99):10.2f}")
        print(f"{'ratio DDS / in-process, ' + precision:40s}{np.median(remote) / np.median(local):10.2f}"
              f"{np.percentile(remote, 99) / np.percentile(local, 99):10.2f}")
    if 'bfloat16' in rows:
        ref, fast = rows['float32'][1], rows['bfloat16'][1]
        print(f"{'round trip bfloat16 / float32':40s}{np.median(fast) / np.median(ref):10.2f}"
              f"{np.percentile(fast, 99) / np.percentile(ref, 99):10.2f}")
    with domain_id() as domain:
        os.environ['ROS_DOMAIN_ID'] = str(domain)
        with_state, with_key = tables_latency(state, model_path, calls)
    print(f'\npredict_cost_tables, one location pair\'s transit matrix, n = {args.n} ({calls} calls each, interleaved)')
    print(f"{'':40s}{'p50 [ms]':>10s}{'p99 [ms]':>10s}")
    print(f"{'request with the state':40s}{percentile_ms(with_state, 50):10.2f}{percentile_ms(with_state, 99):10.2f}")
    print(f"{'request with the scenario key':40s}{percentile_ms(with_key, 50):10.2f}{percentile_ms(with_key, 99):10.2f}")
    print(f"{'ratio key / state':40s}{np.median(with_key) / np.median(with_state):10.2f}"
          f"{np.percentile(with_key, 99) / np.percentile(with_state, 99):10.2f}")
    best = min(percentile_ms(remote, 99) for _, remote in rows.values())
    default = percentile_ms(rows[resolve_precision('auto')][1], 99)
    print(f"target p99 <= 20 ms with the default precision: {'met' if default <= 20.0 else 'NOT met'} "
          f"({default:.1f} ms; best {best:.1f} ms)")
    return 0


if __name__ == '__main__':
    sys.exit(main())

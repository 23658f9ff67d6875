"""dual-arm-demo: the whole suite on a default scenario, driven as a cell controller would drive it.

Brings the suite up (bringup, with the recorder), calls `dual_arm/rearrange`, prints the executed
schedule, and writes into a folder of its own, `<out>/<date-time>/` (`<out>/latest` links to the
newest; no earlier run is touched): the rosbag2 (MCAP), summary.json, gantt.png and run.gif (both
drawn from the bag). `make demo` runs it with the defaults below. If the suite exits while starting
or running, the demo stops within a second or so and prints the last lines of the log of the node
that exited.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from datetime import datetime

import yaml

from dual_arm_scheduler.paths import package_data_dir

DEFAULT_OUT = 'runs/demo'
LOG_TAIL_LINES = 15
# how bringup's log names a child that exited: a bad configuration (exit 2, its one line), or any code
CHILD_EXITED = re.compile(r'bringup: (\w+): bad configuration|(\w+) exited with code (-?\d+)')


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog='dual-arm-demo', description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--method', default='portfolio+ls',
                        help='scheduling method (portfolio+ls, rl+ls, rl, greedy, matching, exact, mtsp, ...)')
    parser.add_argument('--n-tasks', type=int, default=10, help='boxes in the sampled scenario')
    parser.add_argument('--seed', type=int, default=7, help='scenario seed')
    parser.add_argument('--time-scale', type=float, default=2.0, help='cell seconds per wall second')
    parser.add_argument('--out', default=DEFAULT_OUT,
                        help='parent folder: each run writes to <out>/<date-time>/, <out>/latest links to it')
    parser.add_argument('--predictor-model', default='', help="cost predictor checkpoint ('' = shipped)")
    parser.add_argument('--allocator-model', default='', help="RL allocator checkpoint ('' = shipped)")
    parser.add_argument('--cell-config', default='',
                        help="cell YAML for every node ('' = dual_arm_sim's config/cell.yaml); its predictor "
                             "with --predictor-model (dual-arm-calibrate makes one)")
    parser.add_argument('--no-gif', action='store_true', help='skip the animation')
    args = parser.parse_args(argv)
    args.cell_config = str(Path(args.cell_config).resolve()) if args.cell_config else ''
    if args.n_tasks < 1 or args.seed < 0 or args.time_scale <= 0:
        parser.error('--n-tasks must be >= 1, --seed >= 0 and --time-scale > 0')
    return args


def write_params(args: argparse.Namespace, out: Path) -> Path:
    """The suite's default parameters with the demo's scenario, method and speed."""
    params = yaml.safe_load((package_data_dir('config') / 'suite.yaml').read_text())
    params['/**']['ros__parameters'].update(cell_config=args.cell_config)
    params['/**/simulator']['ros__parameters'].update(n_tasks=args.n_tasks, seed=args.seed,
                                                      time_scale=args.time_scale)
    params['/**/scheduler']['ros__parameters'].update(method=args.method, allocator_model=args.allocator_model)
    params['/**/cost_predictor']['ros__parameters']['model_path'] = args.predictor_model
    path = out / 'params.yaml'
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    return path


def start_bringup(params: Path, out: Path) -> subprocess.Popen:
    argv = [sys.executable, '-m', 'dual_arm_scheduler.ros.bringup', '--ros-args',
            '-p', f'params_file:={params}', '-p', 'record:=true', '-p', f'output_dir:={out}']
    log = open(out / 'bringup.log', 'wb')
    return subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def stop_bringup(bringup: subprocess.Popen, timeout_s: float = 30.0) -> int:
    if bringup.poll() is None:
        os.killpg(bringup.pid, signal.SIGINT)
        try:
            bringup.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(bringup.pid, signal.SIGKILL)
            bringup.wait()
    return bringup.returncode


def run_folder(parent: Path) -> Path:
    """A new folder for this run under `parent` and the `latest` link to it; earlier runs stay."""
    parent.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now().strftime('%Y%m%d-%H%M%S')
    out, k = parent / stamp, 1
    while True:
        try:
            out.mkdir()
            break
        except FileExistsError:
            k += 1
            out = parent / f'{stamp}-{k}'
    latest = parent / 'latest'
    if latest.is_symlink() or not latest.exists():
        temporary = parent / f'.latest-{os.getpid()}'
        temporary.unlink(missing_ok=True)
        temporary.symlink_to(out.name)
        temporary.replace(latest)      # atomic: `latest` always names a whole run
    return out


def log_tail(path: Path, lines: int = LOG_TAIL_LINES) -> str:
    if not path.is_file():
        return f'(no log at {path})'
    text = path.read_text(errors='replace').rstrip('\n').splitlines()
    return '\n'.join(f'    {line}' for line in text[-lines:])


def exit_report(bringup: subprocess.Popen, out: Path) -> str:
    """Why the suite is gone: which child exited (bringup's log says), and that child's last lines."""
    bringup_log = (out / 'bringup.log').read_text(errors='replace') if (out / 'bringup.log').is_file() else ''
    found = CHILD_EXITED.findall(bringup_log)
    if found:
        bad_name, name, code = found[-1]
        name, code = (bad_name, '2') if bad_name else (name, code)
        return (f'{name} exited with code {code}; last lines of {out}/logs/{name}.log:\n'
                + log_tail(out / 'logs' / f'{name}.log'))
    return (f'bringup exited with code {bringup.returncode}; last lines of {out}/bringup.log:\n'
            + log_tail(out / 'bringup.log'))


def drive(args: argparse.Namespace, bringup: subprocess.Popen, out: Path):
    """Be the cell controller: rearrange everything, printing feedback as it comes; give up as soon
    as bringup has exited (a child died), whatever the controller was waiting for."""
    import rclpy

    from dual_arm_scheduler.ros.cell_controller import CellController

    def watchdog() -> str:
        return '' if bringup.poll() is None else exit_report(bringup, out)

    rclpy.init(args=[])
    controller = CellController('demo_cell_controller', watchdog=watchdog)
    try:
        controller.wait_for_suite(timeout_s=120.0)
        print(f'[demo] suite up; rearranging {args.n_tasks} boxes with method {args.method!r}', flush=True)
        return controller.rearrange(args.method, on_feedback=lambda f: print(
            f'[demo]   step {f.step:2d}: {f.tasks_done:2d} tasks done, {f.cost_so_far:6.2f} s, '
            f'{f.step_backs} step-backs', flush=True))
    finally:
        controller.destroy_node()
        rclpy.try_shutdown()


def print_schedule(result) -> None:
    print(f'[demo] executed schedule ({result.executed.method}):')
    for k, step in enumerate(result.executed.steps, start=1):
        left = 'idle' if step.left_task < 0 else f'task {step.left_task}'
        right = 'idle' if step.right_task < 0 else f'task {step.right_task}'
        print(f'[demo]   {k:2d}. left {left:8s} right {right:8s} predicted '
              f'{step.predicted_transit:5.2f} + {step.predicted_transfer:5.2f} s')
    print(f'[demo] success={result.success}; total cost {result.total_cost:.2f} s on the cell clock '
          f'(measured motion, with return home); {result.step_backs} step-backs; planning '
          f'{result.executed.planning_time:.2f} s' + (f': {result.message}' if result.message else ''))


def write_outputs(args, out: Path, result, elapsed_s: float) -> dict:
    from ament_index_python.packages import get_package_share_directory

    from dual_arm_scheduler.tools.bag import make_typestore
    from dual_arm_scheduler.tools.run_report import animation_gif, gantt_chart, read_recording
    from dual_arm_sim.cell import load_cell_config
    from dual_arm_sim.render import BoxView, Camera, CellRenderer

    typestore = make_typestore([(get_package_share_directory('dual_arm_msgs'), 'dual_arm_msgs')])
    recording = read_recording(out / 'bag', typestore)   # on the cell's clock: the bag's /clock
    outputs = {'bag': str(out / 'bag'),
               'gantt': str(gantt_chart(recording, out / 'gantt.png',
                                        f'{args.method}: n = {args.n_tasks}, seed {args.seed}'))}
    if not args.no_gif:
        config = load_cell_config(args.cell_config or None)
        renderer = CellRenderer(config, Camera(width_px=320, height_px=240))
        first = recording.workspace[0][1]
        renderer.set_targets([BoxView((t.place_pose.position.x, t.place_pose.position.y, 0.0), 0.0,
                                      (t.size.x, t.size.y, t.size.z)) for t in first.tasks])
        cell_joint_order = [f'{arm.name}_{j}' for arm in config.arms for j in arm.joints]
        outputs['gif'] = str(animation_gif(recording, renderer, out / 'run.gif', joint_order=cell_joint_order))
        renderer.close()
    summary = {
        'method': args.method, 'n_tasks': args.n_tasks, 'seed': args.seed, 'time_scale': args.time_scale,
        'success': bool(result.success), 'message': result.message,
        'total_cost_s': float(result.total_cost), 'step_backs': int(result.step_backs),
        'cost_rebuilt_from_bag_s': recording.rebuilt_cost_s(),
        'planning_time_s': float(result.executed.planning_time),
        'predicted_cost_s': float(result.executed.predicted_cost),
        'steps': [{'left_task': s.left_task, 'right_task': s.right_task,
                   'predicted_transit_s': round(float(s.predicted_transit), 4),
                   'predicted_transfer_s': round(float(s.predicted_transfer), 4)}
                  for s in result.executed.steps],
        'bag_message_counts': recording.topic_counts, 'demo_wall_time_s': round(elapsed_s, 1),
        'outputs': outputs,
    }
    (out / 'summary.json').write_text(json.dumps(summary, indent=2))
    return summary


def main(argv: list[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    t0 = time.monotonic()
    out = run_folder(Path(args.out).resolve())
    bringup = start_bringup(write_params(args, out), out)
    print(f'[demo] bringing the suite up (run folder {out}, logs in {out}/logs)', flush=True)
    try:
        outcome = drive(args, bringup, out)
    except Exception as error:  # noqa: BLE001 - the demo reports any failure, with its cause
        stop_bringup(bringup)
        print(f'[demo] FAILED: {error}', file=sys.stderr)
        return 1
    code = stop_bringup(bringup)
    result = outcome.result
    print_schedule(result)
    if code != 0:
        print(f'[demo] bringup exited with {code} (see {out}/bringup.log)', file=sys.stderr)
    summary = write_outputs(args, out, result, time.monotonic() - t0)
    print(f"[demo] outputs in {out}: bag/, summary.json, gantt.png{', run.gif' if 'gif' in summary['outputs'] else ''}")
    print(f"[demo] demo wall time {summary['demo_wall_time_s']:.1f} s (suite start-up and the "
          'rearrangement; the cell-clock cost is the total cost above)')
    return 0 if result.success and code == 0 else 1


if __name__ == '__main__':
    sys.exit(main())

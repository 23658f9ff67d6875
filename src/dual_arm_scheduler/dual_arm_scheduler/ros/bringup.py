"""bringup: start the whole suite as separate processes with one parameters file, and keep it whole.

Starts (optionally) the recorder, then simulator, cost_predictor, executor and scheduler, each in its
own process group, with the same `--params-file` and the bringup's own namespace; waits until each
one's interface appears on the ROS graph; then watches them. SIGINT or SIGTERM (also when bringup
runs as a background job) stops all children and exits 0; a child that dies stops the rest and
exits 3; a bad parameter of bringup's own, a child that exits 2 during start-up (a bad parameter or
config: its one line is repeated) or a child that never becomes ready exits 2. The children die
with bringup even when it is killed (supervisor: PR_SET_PDEATHSIG). A node parameter given to
bringup (`-p method:=greedy`) goes to the children that declare it; one that no child declares is
refused (exit 2).
"""
from __future__ import annotations

import importlib
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import rclpy
import yaml
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from dual_arm_sim.ros.health import Health
from dual_arm_sim.ros.main import (EXIT_BAD_CONFIGURATION, STARTUP_ERRORS, StopSignals,
                                   init_without_signal_handlers, log_stopped, shut_down_during_wait)
from dual_arm_sim.ros.params import ParamSpec, command_line_overrides, declare, print_help_if_asked, \
    purpose_of
from dual_arm_scheduler.paths import package_data_dir
from dual_arm_scheduler.ros.supervisor import ChildSpec, Supervisor

EXIT_OK, EXIT_NOT_READY, EXIT_CHILD_DIED = 0, 2, 3


@dataclass(frozen=True)
class SuiteMember:
    """One executable of the suite and what on the ROS graph says it is ready."""

    name: str
    module: str
    ready_service: str | None  # relative service name; None = the node's name on the graph


SUITE = (
    SuiteMember('recorder', 'dual_arm_scheduler.ros.recorder', None),
    SuiteMember('simulator', 'dual_arm_sim.ros.simulator', 'simulator/reset'),
    SuiteMember('cost_predictor', 'dual_arm_scheduler.ros.cost_predictor',
                'cost_predictor/predict_costs'),
    SuiteMember('executor', 'dual_arm_scheduler.ros.executor',
                'executor/execute_joint_action/_action/send_goal'),
    SuiteMember('scheduler', 'dual_arm_scheduler.ros.scheduler',
                'dual_arm/rearrange/_action/send_goal'),
)


def default_params_file() -> str:
    return str(package_data_dir('config') / 'suite.yaml')


def last_line(path: Path) -> str:
    """The last non-empty line of a child's log (its one-line start-up error), '' if none."""
    if not path.is_file():
        return ''
    lines = [line for line in path.read_text(errors='replace').splitlines() if line.strip()]
    return lines[-1].strip() if lines else ''


SPECS = (
    ParamSpec('params_file', '', "parameters YAML given to every child ('' = the package's "
              'config/suite.yaml)', read_only=True),
    ParamSpec('record', False, 'also start the recorder (rosbag2, MCAP) of every suite topic',
              read_only=True),
    ParamSpec('output_dir', 'runs/latest', 'where the recorder writes its bag and where child logs go',
              read_only=True),
    ParamSpec('ready_timeout_s', 90.0, 'how long each child may take to appear on the ROS graph [s]',
              minimum=0.0, above_minimum=True, read_only=True),
)


def forwarded_parameters(argv: Sequence[str], members: Sequence[SuiteMember]) -> dict[str, dict]:
    """Each member's share of the `-p name:=value` given to bringup that are not bringup's own.

    A name goes to every member that declares it (read from the members' parameter tables, which
    are imported only when there is something to forward); ValueError names one that none declares.
    Values are YAML, as rcl reads `-p` values.
    """
    own = {spec.name for spec in SPECS}
    given = [(name, value) for name, value in command_line_overrides(argv) if name not in own]
    shares: dict[str, dict] = {member.name: {} for member in members}
    if not given:
        return shares
    tables = {member.name: {spec.name for spec in importlib.import_module(member.module).SPECS}
              for member in members}
    for name, value in given:
        takers = [member for member, names in tables.items() if name in names]
        if not takers:
            raise ValueError(f'no node of the suite declares parameter {name!r} (-p {name}:={value}); '
                             f'bringup declares: {", ".join(sorted(own))}')
        for member in takers:
            shares[member][name] = yaml.safe_load(value)
    return shares


def write_forwarded(shares: dict[str, dict], path: Path) -> Path | None:
    """A params file of node-named sections: these outrank the suite file's per-node sections,
    which a `-p` (a wildcard override) would not."""
    sections = {f'/**/{member}': {'ros__parameters': values} for member, values in shares.items()
                if values}
    if not sections:
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(sections))
    return path


class Bringup(Node):
    def __init__(self, argv: Sequence[str], stop: StopSignals | None = None):
        super().__init__('bringup')
        self.stop = stop
        forwarded = {name for name, _ in command_line_overrides(argv)} - {spec.name for spec in SPECS}
        p = declare(self, SPECS, argv, passed_on=forwarded)
        self.params_file = p['params_file'] or default_params_file()
        if not Path(self.params_file).is_file():
            raise ValueError(f'params_file {self.params_file} does not exist')
        self.output_dir = Path(p['output_dir'])
        self.ready_timeout_s = float(p['ready_timeout_s'])
        self.members = [m for m in SUITE if m.name != 'recorder' or p['record']]
        self.forwarded_file = write_forwarded(forwarded_parameters(argv, self.members),
                                              self.output_dir / 'logs' / 'bringup_parameters.yaml')
        self.supervisor = Supervisor(log_dir=self.output_dir / 'logs')
        self.health = Health(self)

    def child_argv(self, member: SuiteMember) -> tuple[str, ...]:
        namespace = self.get_namespace()
        argv = [sys.executable, '-m', member.module, '--ros-args',
                '--params-file', self.params_file, '-r', f'__ns:={namespace}']
        if namespace != '/':   # each cell's own clock: the simulator publishes <ns>/clock
            argv += ['-r', f'/clock:={namespace}/clock']
        if member.name == 'recorder':
            argv += ['-p', f"output_dir:={self.output_dir / 'bag'}"]
        if self.forwarded_file is not None:
            argv += ['--params-file', str(self.forwarded_file)]
        return tuple(argv)

    def start_all(self) -> int:
        """Start every child at once (they do not depend on each other to start), then wait for each."""
        for member in self.members:
            self.supervisor.start(ChildSpec(member.name, self.child_argv(member)))
            self.get_logger().info(f'started {member.name}')
        for member in self.members:
            status = self.wait_ready(member)
            if status != EXIT_OK:
                return status
        self.health.ready()
        self.get_logger().info(f'suite ready: {", ".join(m.name for m in self.members)}')
        return EXIT_OK

    def wait_ready(self, member: SuiteMember) -> int:
        deadline = time.monotonic() + self.ready_timeout_s
        while time.monotonic() < deadline:
            if self.stopping():
                return EXIT_OK
            exited = self.supervisor.first_exit()
            if exited is not None:
                return self.start_up_failed(exited)
            if self.is_ready(member):
                return EXIT_OK
            rclpy.spin_once(self, timeout_sec=0.1)
        self.get_logger().error(f'{member.name} not ready after {self.ready_timeout_s:.0f} s')
        return EXIT_NOT_READY

    def start_up_failed(self, exited) -> int:
        """A child exited before the suite was up: 2 (and its line) for a bad configuration."""
        log = self.output_dir / 'logs' / f'{exited.name}.log'
        if exited.returncode == EXIT_BAD_CONFIGURATION:
            print(f'bringup: {exited.name}: bad configuration: {last_line(log)}', file=sys.stderr)
            return EXIT_NOT_READY
        self.get_logger().error(f'{exited.name} exited with code {exited.returncode} '
                                f'during start-up (log: {log})')
        return EXIT_CHILD_DIED

    def stopping(self) -> bool:
        return self.stop is not None and self.stop.is_set()

    def is_ready(self, member: SuiteMember) -> bool:
        namespace = self.get_namespace().rstrip('/')
        if member.ready_service is None:
            return any(name == member.name and ns.rstrip('/') == namespace
                       for name, ns in self.get_node_names_and_namespaces())
        wanted = f'{namespace}/{member.ready_service}'
        return any(name == wanted for name, _ in self.get_service_names_and_types())

    def watch(self) -> int:
        """Block until a child dies (EXIT_CHILD_DIED) or the process is interrupted."""
        while rclpy.ok(context=self.context) and not self.stopping():
            exited = self.supervisor.first_exit()
            if exited is not None:
                self.get_logger().error(f'{exited.name} exited with code {exited.returncode}; '
                                        f'stopping the suite (log: {self.output_dir}/logs)')
                return EXIT_CHILD_DIED
            rclpy.spin_once(self, timeout_sec=0.2)
        return EXIT_OK

    def stop_all(self) -> None:
        codes = self.supervisor.stop_all()
        print(f'bringup: stopped {", ".join(f"{k}={v}" for k, v in codes.items())}', flush=True)


def main(args=None) -> int:
    argv = args if args is not None else sys.argv
    if print_help_if_asked(argv, 'bringup', purpose_of(__doc__), SPECS):
        return EXIT_OK
    stop = init_without_signal_handlers(args)
    try:
        node = Bringup(argv, stop)
    except STARTUP_ERRORS as error:
        print(f'bringup: {error}', file=sys.stderr)
        rclpy.try_shutdown()
        return EXIT_NOT_READY
    status = EXIT_OK
    try:
        status = node.start_all()
        if status == EXIT_OK:
            status = node.watch()
    except ExternalShutdownException:
        status = EXIT_OK
    except RuntimeError as error:
        if not shut_down_during_wait(error, node.context):
            raise
        status = EXIT_OK
    finally:
        node.stop_all()
        logger = node.get_logger()
        node.destroy_node()
        rclpy.try_shutdown()
        log_stopped(logger, stop, status)
    return status


if __name__ == '__main__':
    sys.exit(main())

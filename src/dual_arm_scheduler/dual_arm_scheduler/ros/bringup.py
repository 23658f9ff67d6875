"""bringup: start the whole suite as separate processes with one parameters file, and keep it whole.

Starts (optionally) the recorder, then simulator, cost_predictor, executor and scheduler, each in its
own process group, with the same `--params-file` and the bringup's own namespace; waits until each
one's interface appears on the ROS graph; then watches them. SIGINT or SIGTERM (also when bringup
runs as a background job) stops all children and exits 0; a child that dies stops the rest and
exits 3; a bad parameter of bringup's own, a child that exits 2 during start-up (a bad parameter or
config: its one line is repeated) or a child that never becomes ready exits 2. The children die
with bringup even when it is killed (supervisor: PR_SET_PDEATHSIG).
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from dual_arm_sim.ros.main import (EXIT_BAD_CONFIGURATION, STARTUP_ERRORS, StopSignals,
                                   init_without_signal_handlers, shut_down_during_wait)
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


class Bringup(Node):
    def __init__(self, stop: StopSignals | None = None):
        super().__init__('bringup')
        self.stop = stop
        self.declare_parameter('params_file', '', ParameterDescriptor(
            description="parameters YAML given to every child ('' = the package's config/suite.yaml)"))
        self.declare_parameter('record', False, ParameterDescriptor(
            description='also start the recorder (rosbag2, MCAP) of every suite topic'))
        self.declare_parameter('output_dir', 'runs/latest', ParameterDescriptor(
            description='where the recorder writes its bag and where child logs go'))
        self.declare_parameter('ready_timeout_s', 90.0, ParameterDescriptor(
            description='how long each child may take to appear on the ROS graph [s]'))
        self.params_file = self.get_parameter('params_file').value or default_params_file()
        if not Path(self.params_file).is_file():
            raise ValueError(f'params_file {self.params_file} does not exist')
        self.output_dir = Path(self.get_parameter('output_dir').value)
        self.ready_timeout_s = float(self.get_parameter('ready_timeout_s').value)
        if not self.ready_timeout_s > 0:
            raise ValueError(f'ready_timeout_s must be > 0, got {self.ready_timeout_s}')
        self.members = [m for m in SUITE
                        if m.name != 'recorder' or self.get_parameter('record').value]
        self.supervisor = Supervisor(log_dir=self.output_dir / 'logs')

    def child_argv(self, member: SuiteMember) -> tuple[str, ...]:
        argv = [sys.executable, '-m', member.module, '--ros-args',
                '--params-file', self.params_file, '-r', f'__ns:={self.get_namespace()}']
        if member.name == 'recorder':
            argv += ['-p', f"output_dir:={self.output_dir / 'bag'}"]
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
    stop = init_without_signal_handlers(args)
    try:
        node = Bringup(stop)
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
        node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == '__main__':
    sys.exit(main())

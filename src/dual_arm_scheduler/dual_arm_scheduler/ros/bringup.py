"""bringup: start the whole suite as separate processes with one parameters file, and keep it whole.

Starts (optionally) the recorder, then simulator, cost_predictor, executor and scheduler, each in its
own process group, with the same `--params-file` and the bringup's own namespace; waits until each
one's interface appears on the ROS graph; then watches them. Ctrl-C (or SIGTERM) stops all children
and exits 0; a child that dies stops the rest and exits 3; a child that never becomes ready exits 2.
"""
from __future__ import annotations

import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from dual_arm_sim.ros.main import raise_keyboard_interrupt, shut_down_during_wait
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


class Bringup(Node):
    def __init__(self):
        super().__init__('bringup')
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
            exited = self.supervisor.first_exit()
            if exited is not None:
                self.get_logger().error(f'{exited.name} exited with code {exited.returncode} '
                                        f'during start-up (log: {self.output_dir}/logs)')
                return EXIT_CHILD_DIED
            if self.is_ready(member):
                return EXIT_OK
            rclpy.spin_once(self, timeout_sec=0.1)
        self.get_logger().error(f'{member.name} not ready after {self.ready_timeout_s:.0f} s')
        return EXIT_NOT_READY

    def is_ready(self, member: SuiteMember) -> bool:
        namespace = self.get_namespace().rstrip('/')
        if member.ready_service is None:
            return any(name == member.name and ns.rstrip('/') == namespace
                       for name, ns in self.get_node_names_and_namespaces())
        wanted = f'{namespace}/{member.ready_service}'
        return any(name == wanted for name, _ in self.get_service_names_and_types())

    def watch(self) -> int:
        """Block until a child dies (EXIT_CHILD_DIED) or the process is interrupted."""
        while rclpy.ok(context=self.context):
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
    rclpy.init(args=args if args is not None else sys.argv)
    signal.signal(signal.SIGTERM, raise_keyboard_interrupt)
    try:
        node = Bringup()
    except ValueError as error:
        print(f'bringup: {error}', file=sys.stderr)
        rclpy.try_shutdown()
        return EXIT_NOT_READY
    status = EXIT_OK
    try:
        status = node.start_all()
        if status == EXIT_OK:
            status = node.watch()
    except (KeyboardInterrupt, ExternalShutdownException):
        status = EXIT_OK
    except RCLError as error:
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

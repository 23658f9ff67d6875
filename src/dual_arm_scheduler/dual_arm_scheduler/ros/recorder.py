"""recorder: every topic of the suite (and its actions' feedback/status) into a rosbag2 in MCAP.

Discovers the wanted topics periodically; once a topic has publishers it subscribes with `raw=True`
and the QoS those publishers offer (transient-local when they all are, so latched samples published
before the recorder joined are captured), and writes the CDR bytes unchanged through
`dual_arm_scheduler.tools.bag` (rosbags, metadata version 9, the publishers' offered QoS profiles and the
dual_arm_msgs definitions registered). Every `flush_period_s` the pending MCAP chunk goes to the
file, so a killed recorder loses at most that much: `dual-arm-bag recover BAG` then rebuilds a
finished bag and its metadata.yaml. On SIGINT / SIGTERM it stops taking new work, drains what
has already arrived, closes the bag and prints how many messages each topic got.

Each message is stamped on arrival by the node's clock: under `use_sim_time` (the suite runs it
so, as `ros2 bag record --use-sim-time`) that is the cell's clock, the one every cost and record
is in; messages that arrive before the first `/clock` are held and stamped with its time.
Discovery and flushing run on the steady clock, so a paused cell still has its bag flushed.
"""
from __future__ import annotations

import importlib
import sys
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import rclpy
from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)

from dual_arm_sim.ros.health import Health
from dual_arm_sim.ros.main import (EXIT_BAD_CONFIGURATION, STARTUP_ERRORS, exit_process,
                                   init_without_signal_handlers)
from dual_arm_sim.ros.params import ParamSpec, declare, print_help_if_asked, purpose_of
from dual_arm_scheduler.tools.bag import (BagTypes, BagWriter, QosOffer, SubscriptionQos,
                                    adapted_subscription_qos, matches_every_offer)

# docs/ros_api.md: the suite's topics and actions (relative names)
SUITE_TOPICS = ('joint_states', 'workspace/state', 'workspace/markers',
                'arm_controller/joint_trajectory', 'arm_controller/status',
                'scheduler/schedule', 'scheduler/status', 'executor/executed_joint_actions', 'clock',
                '/diagnostics')
SUITE_ACTIONS = ('executor/execute_joint_action', 'dual_arm/rearrange')
INTERFACE_PACKAGES = ('dual_arm_msgs',)
DRAIN_QUIET_S = 0.3       # at shutdown: stop once nothing arrived for this long
DRAIN_MAX_S = 1.0         # with the close and the exit, inside every node's 2 s stop bound
MAX_BEFORE_CLOCK = 10_000  # messages held under use_sim_time until the first /clock
SPECS = (
    ParamSpec('output_dir', '', "the bag directory to create (must not exist); '' = "
              'rosbag2_<date-time>', read_only=True),
    ParamSpec('topics', [], "topics to record (relative names resolve in the namespace); empty = the "
              "suite's topics and action feedback/status", read_only=True),
    ParamSpec('discovery_period_s', 0.5, 'how often the ROS graph is searched for the topics [s]',
              minimum=0.0, above_minimum=True, read_only=True),
    ParamSpec('flush_period_s', 1.0, 'how often written messages are flushed to the MCAP file [s]: what '
              'a crash of the recorder can lose', minimum=0.0, above_minimum=True, read_only=True),
)


def suite_topics() -> list[str]:
    """Relative names of everything the recorder records by default."""
    return list(SUITE_TOPICS) + [f'{a}/_action/{t}' for a in SUITE_ACTIONS for t in ('feedback', 'status')]


def message_class(type_name: str):
    """'pkg/msg/Type', 'pkg/action/Name_FeedbackMessage', 'pkg/srv/Name_Event'... -> its class.

    Types derived from an action or a service are not exported by `pkg.action` / `pkg.srv`;
    they sit in the generated module of their interface (`Name.Impl.FeedbackMessage` is the same
    class), so they are looked up there.
    """
    package, kind, name = type_name.split('/')
    module = importlib.import_module(f'{package}.{kind}')
    if hasattr(module, name):
        return getattr(module, name)
    interface = getattr(module, name.split('_')[0])
    return getattr(sys.modules[interface.__module__], name)


def qos_offer(profile: QoSProfile) -> QosOffer:
    """rclpy's view of a publisher's QoS -> the plain record the bag stores."""
    return QosOffer(
        reliability='reliable' if profile.reliability == ReliabilityPolicy.RELIABLE else 'best_effort',
        durability=('transient_local' if profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                    else 'volatile'),
        history='keep_all' if profile.history == HistoryPolicy.KEEP_ALL else 'keep_last',
        depth=int(profile.depth),
        deadline_ns=profile.deadline.nanoseconds, lifespan_ns=profile.lifespan.nanoseconds,
        liveliness=('manual_by_topic' if profile.liveliness == LivelinessPolicy.MANUAL_BY_TOPIC
                    else 'automatic'),
        liveliness_lease_duration_ns=profile.liveliness_lease_duration.nanoseconds)


def default_bag_path() -> Path:
    return Path(datetime.now().strftime('rosbag2_%Y_%m_%d-%H_%M_%S'))


@dataclass
class _Recorded:
    subscription: object
    type_name: str
    asked: SubscriptionQos


class Recorder(Node):
    """Subscribes to each wanted topic as it appears and writes it to one bag."""

    def __init__(self) -> None:
        super().__init__('recorder')
        params = declare(self, SPECS)
        wanted = [t for t in params['topics'] if t] or suite_topics()
        self.wanted = sorted({self.resolve_topic_name(t) for t in wanted})
        path = Path(params['output_dir'] or default_bag_path())
        types = BagTypes([(get_package_share_directory(p), p) for p in INTERFACE_PACKAGES])
        self.bag = BagWriter(path, types)
        self.health = Health(self)
        self.last_message_s = time.monotonic()
        self._recorded = {}
        self._before_clock: list[tuple[str, bytes]] = []    # under use_sim_time, until /clock runs
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(float(params['discovery_period_s']), self.discover, clock=steady)
        self.create_timer(float(params['flush_period_s']), self.bag.flush, clock=steady)
        self.discover()
        self.health.ready()
        self.get_logger().info(f'recording {len(self.wanted)} topics into {path}')

    def discover(self) -> None:
        """Subscribe to every wanted topic that has publishers; re-subscribe when a new publisher's
        offer would not match the current subscription (e.g. a volatile one on a latched topic)."""
        types = dict(self.get_topic_names_and_types())
        for topic in self.wanted:
            if topic not in types or (topic in self._recorded and self._recorded[topic] is None):
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue          # only subscribers so far: wait to see what is offered
            if topic in self._recorded:
                self._adapt(topic, [qos_offer(p.qos_profile) for p in publishers])
                continue
            type_name = types[topic][0]
            if len(types[topic]) > 1:
                self.get_logger().warning(f'{topic} has several types {types[topic]}; recording {type_name}')
            try:
                if type_name not in self.bag.types:
                    raise ValueError(f'type {type_name} has no definition')
                self._subscribe(topic, type_name, [qos_offer(p.qos_profile) for p in publishers])
            except (ValueError, AttributeError, ImportError) as error:
                self.get_logger().error(f'{topic} is not recorded: {error}')
                self._recorded[topic] = None

    def _subscribe(self, topic: str, type_name: str, offers: list[QosOffer]) -> None:
        asked = adapted_subscription_qos(offers)
        qos = QoSProfile(depth=asked.depth, reliability=(
            ReliabilityPolicy.RELIABLE if asked.reliability == 'reliable' else ReliabilityPolicy.BEST_EFFORT),
            durability=(DurabilityPolicy.TRANSIENT_LOCAL if asked.durability == 'transient_local'
                        else DurabilityPolicy.VOLATILE))
        self.bag.add_topic(topic, type_name, offers)
        subscription = self.create_subscription(
            message_class(type_name), topic, lambda data, topic=topic: self._on_message(topic, data),
            qos, raw=True)
        self._recorded[topic] = _Recorded(subscription, type_name, asked)
        self.get_logger().info(f'recording {topic} [{type_name}] ({asked.reliability}, {asked.durability})')

    def _adapt(self, topic: str, offers: list[QosOffer]) -> None:
        recorded = self._recorded[topic]
        if matches_every_offer(recorded.asked, offers):
            return
        # the new subscription is made before the old one goes, so publishing never meets a gap
        # (what the old one had queued but not yet handed over is dropped with it)
        old = recorded.subscription
        self.get_logger().warning(f'{topic}: a publisher offers QoS the subscription does not match; '
                                  're-subscribing')
        self._subscribe(topic, recorded.type_name, offers)
        self.destroy_subscription(old)

    def _on_message(self, topic: str, data: bytes) -> None:
        now_ns = self.get_clock().now().nanoseconds
        if now_ns == 0 and len(self._before_clock) < MAX_BEFORE_CLOCK:   # sim time, no /clock yet
            self._before_clock.append((topic, data))
        else:
            self.write_held(now_ns)
            self.bag.write(topic, now_ns, data)
        self.last_message_s = time.monotonic()
        self.health.count('messages')

    def write_held(self, stamp_ns: int) -> None:
        """Write the messages held for the first /clock, stamped `stamp_ns`."""
        for topic, data in self._before_clock:
            self.bag.write(topic, stamp_ns, data)
        self._before_clock.clear()

    def close(self) -> None:
        """Close the bag; messages still held for a /clock that never came are stamped 0."""
        if self._before_clock:
            self.get_logger().warning(f'no /clock came under use_sim_time: {len(self._before_clock)} '
                                      'messages stamped 0')
            self.write_held(0)
        self.bag.close()

    def summary(self) -> str:
        counts = ', '.join(f'{t}: {n}' for t, n in sorted(self.bag.counts.items()))
        return f'recorder: wrote {sum(self.bag.counts.values())} messages to {self.bag.path} ({counts})'


def _drain(executor: SingleThreadedExecutor, node: Recorder) -> None:
    """Write what already arrived: spin until the topics were quiet for DRAIN_QUIET_S."""
    deadline = time.monotonic() + DRAIN_MAX_S
    node.last_message_s = time.monotonic()
    while time.monotonic() < deadline and time.monotonic() - node.last_message_s < DRAIN_QUIET_S:
        executor.spin_once(timeout_sec=0.05)


def main(args=None) -> int:
    if print_help_if_asked(args, 'recorder', purpose_of(__doc__), SPECS):
        return 0
    # the recorder handles SIGINT/SIGTERM itself (main.StopSignals): rclpy's handler would shut the
    # context down before the last messages are taken and the bag is closed
    stop = init_without_signal_handlers(args)
    try:
        node = Recorder()
    except STARTUP_ERRORS + (PackageNotFoundError,) as error:
        print(f'recorder: {error}', file=sys.stderr)
        rclpy.try_shutdown()
        return EXIT_BAD_CONFIGURATION
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
        if rclpy.ok():
            _drain(executor, node)
    except ExternalShutdownException:
        pass
    finally:
        node.close()
        print(node.summary(), flush=True)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    if args is None:
        exit_process(0)
    return 0


if __name__ == '__main__':
    sys.exit(main())

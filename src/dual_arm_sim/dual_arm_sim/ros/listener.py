"""High-rate topics on an executor of their own, beside a node that needs a MultiThreadedExecutor.

A MultiThreadedExecutor hands every ready message to its thread pool and rebuilds its wait set
over all of the node's entities meanwhile: joint_states at 100 Hz cost a node spun that way 38 %
of a core, against 12.7 % on a SingleThreadedExecutor (measured here, one subscription, nothing
else running). On the cell's two cores that idle load competes with planning, so the executor's
joint_states and the scheduler's /clock arrive on a `TopicListener`: a small node of their own
("<node>_listener", in the owner's namespace, rosout and parameter services off), spun by a
SingleThreadedExecutor on a thread of its own.

Under the owner's `use_sim_time`, rclpy's time source subscribes the owner itself to /clock: 50
wake-ups a second of the owner's MultiThreadedExecutor, each rebuilding its wait set in Python while
holding the GIL (measured in the scheduler: its main thread busy about half the time, a plan on kept
tables up to 2x slower than in-process). With `sim_clock=True` the listener takes /clock instead: a
`rclpy.time_source.TimeSource` fed from the listener's thread drives the owner's clock, and the
owner's own /clock subscription is removed. A later change of `use_sim_time` is still honoured by
the owner's time source (which then subscribes the owner again).

Topic names are resolved by the owner (its namespace and remappings); the listener node reads no
command-line arguments, so a `__node:=` remapping of the owner cannot give both nodes one name.
"""
from __future__ import annotations

import threading
from typing import Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.time_source import TimeSource
from rosgraph_msgs.msg import Clock

Subscription = tuple[type, str, Callable, object]   # (message type, topic, callback, QoS)
SPIN_PERIOD_S = 0.1   # how often the thread looks at its stop flag
CLOCK_TOPIC = '/clock'
CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)   # as rclpy's TimeSource


class TopicListener:
    """`subscriptions` of `owner`, taken on a thread of their own; callbacks run there, in order.
    sim_clock: under the owner's use_sim_time, /clock drives the owner's clock from here too (one
    subscription: a /clock entry of `subscriptions` gets each message after the clock is set)."""

    def __init__(self, owner: Node, subscriptions: Sequence[Subscription], sim_clock: bool = False) -> None:
        self.node = Node(f'{owner.get_name()}_listener', namespace=owner.get_namespace(),
                         context=owner.context, use_global_arguments=False, enable_rosout=False,
                         start_parameter_services=False)
        if sim_clock and owner.get_parameter('use_sim_time').value:
            subscriptions = with_clock(owner, subscriptions)
        for msg_type, topic, callback, qos in subscriptions:
            self.node.create_subscription(msg_type, owner.resolve_topic_name(topic), callback, qos)
        self._executor = SingleThreadedExecutor(context=owner.context)
        self._executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name=f'{owner.get_name()}_listener', daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        context = self.node.context
        while not self._stop.is_set() and rclpy.ok(context=context):
            try:
                self._executor.spin_once(timeout_sec=SPIN_PERIOD_S)
            except ExternalShutdownException:
                return
            except RuntimeError:
                if rclpy.ok(context=context):
                    raise
                return   # the context was shut down between the check and the wait

    def close(self) -> None:
        """Stop the thread and destroy the node (before the owner's context shuts down)."""
        self._stop.set()
        self._thread.join(timeout=2 * SPIN_PERIOD_S + 1.0)
        self._executor.shutdown(timeout_sec=0.5)
        self.node.destroy_node()


def with_clock(owner: Node, subscriptions: Sequence[Subscription]) -> list[Subscription]:
    """`subscriptions` with /clock driving the owner's clock (`take_clock`): chained before the
    owner's own /clock callback where there is one (its QoS kept), else a subscription of its own."""
    set_clock = take_clock(owner)
    clock_topic = owner.resolve_topic_name(CLOCK_TOPIC)
    chained, found = [], False
    for msg_type, topic, callback, qos in subscriptions:
        if owner.resolve_topic_name(topic) == clock_topic:
            callback, found = _chain(set_clock, callback), True
        chained.append((msg_type, topic, callback, qos))
    return chained if found else [*chained, (Clock, CLOCK_TOPIC, set_clock, CLOCK_QOS)]


def _chain(first: Callable, then: Callable) -> Callable:
    def both(msg) -> None:
        first(msg)
        then(msg)
    return both


def take_clock(owner: Node) -> Callable:
    """The callback that drives the owner's clock from /clock (a `TimeSource` of its own, attached to
    the owner's clock), with the owner's own /clock subscription removed."""
    source = TimeSource()
    source.ros_time_is_active = True
    source.attach_clock(owner.get_clock())
    clock_topic = owner.resolve_topic_name(CLOCK_TOPIC)   # as remapped for the owner
    for subscription in list(owner.subscriptions):
        if subscription.topic_name == clock_topic:
            owner.destroy_subscription(subscription)
    return source.clock_callback

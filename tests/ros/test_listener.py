"""TopicListener (dual_arm_sim/ros/listener.py): the owner's topic names, its own thread, a clean close."""
from __future__ import annotations

import threading

import pytest

from harness import wait_for

pytestmark = pytest.mark.ros


def test_the_listener_takes_the_owners_remapped_topic_in_its_namespace_on_a_thread_of_its_own(ros_context, spin_node):
    from rclpy.node import Node
    from std_msgs.msg import String

    from dual_arm_sim.ros.listener import TopicListener

    owner = Node('owner', namespace='/cell7', context=ros_context,
                 cli_args=['--ros-args', '-r', 'chatter:=talk'])
    received: list[tuple[str, str]] = []
    listener = TopicListener(owner, [(String, 'chatter', lambda msg: received.append(
        (msg.data, threading.current_thread().name)), 10)])
    publisher_node = spin_node(Node('publisher', context=ros_context))
    publisher = publisher_node.create_publisher(String, '/cell7/talk', 10)
    try:
        assert listener.node.get_fully_qualified_name() == '/cell7/owner_listener'
        assert wait_for(lambda: publisher.get_subscription_count() == 1, 10.0), 'the listener never subscribed'
        publisher.publish(String(data='hello'))
        assert wait_for(lambda: received, 10.0), 'nothing arrived on the remapped topic'
        assert received[0] == ('hello', 'owner_listener')
    finally:
        listener.close()
        owner.destroy_node()
    assert not any(t.name == 'owner_listener' for t in threading.enumerate()), 'the thread outlived close()'
    assert wait_for(lambda: publisher.get_subscription_count() == 0, 10.0), 'the subscription outlived close()'


def test_under_use_sim_time_the_listener_drives_the_owners_clock_and_the_owner_has_no_clock_subscription(
        ros_context, spin_node):
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile
    from rosgraph_msgs.msg import Clock
    from builtin_interfaces.msg import Time

    from dual_arm_sim.ros.listener import TopicListener

    owner = Node('timed', context=ros_context, parameter_overrides=[Parameter('use_sim_time', value=True)])
    assert [s.topic_name for s in owner.subscriptions] == ['/clock']     # rclpy's own, on the owner
    listener = TopicListener(owner, [], sim_clock=True)
    publisher_node = spin_node(Node('clock_publisher', context=ros_context))
    publisher = publisher_node.create_publisher(Clock, '/clock', QoSProfile(depth=1))
    try:
        assert list(owner.subscriptions) == [] and [s.topic_name for s in listener.node.subscriptions] == ["/clock"]
        assert wait_for(lambda: publisher.get_subscription_count() == 1, 10.0), 'the listener never subscribed'
        for sec in range(100, 103):   # a few: the first may arrive before the subscription matched
            publisher.publish(Clock(clock=Time(sec=sec, nanosec=5)))
            wait_for(lambda: owner.get_clock().now().nanoseconds == sec * 10**9 + 5, 2.0)
        assert owner.get_clock().now().nanoseconds == 102 * 10**9 + 5     # the cell's clock, not the wall's
    finally:
        listener.close()
        owner.destroy_node()


def test_the_owners_own_clock_callback_shares_the_listeners_one_clock_subscription_after_the_clock_is_set(
        ros_context, spin_node):
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile
    from rosgraph_msgs.msg import Clock
    from builtin_interfaces.msg import Time

    from dual_arm_sim.ros.listener import TopicListener

    owner = Node('timed_too', context=ros_context, parameter_overrides=[Parameter('use_sim_time', value=True)])
    seen = []    # (message's time, the owner's clock when its callback ran)
    listener = TopicListener(owner, [(Clock, '/clock', lambda msg: seen.append(
        (msg.clock.sec, owner.get_clock().now().nanoseconds)), QoSProfile(depth=1))], sim_clock=True)
    publisher_node = spin_node(Node('clock_publisher_too', context=ros_context))
    publisher = publisher_node.create_publisher(Clock, '/clock', QoSProfile(depth=1))
    try:
        assert list(owner.subscriptions) == [] and [s.topic_name for s in listener.node.subscriptions] == ['/clock']
        assert wait_for(lambda: publisher.get_subscription_count() == 1, 10.0), 'the listener never subscribed'
        for sec in range(200, 203):   # a few: the first may arrive before the subscription matched
            publisher.publish(Clock(clock=Time(sec=sec)))
            wait_for(lambda: seen and seen[-1][0] == sec, 2.0)
        assert seen and seen[-1][0] == 202
        assert all(clock_ns == sec * 10**9 for sec, clock_ns in seen)    # the clock was set first
    finally:
        listener.close()
        owner.destroy_node()


def test_a_remapped_clock_is_taken_from_the_owners_remapped_topic(ros_context):
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from dual_arm_sim.ros.listener import TopicListener

    owner = Node('remapped', context=ros_context, cli_args=['--ros-args', '-r', '/clock:=/cell_clock'],
                 parameter_overrides=[Parameter('use_sim_time', value=True)])
    assert [s.topic_name for s in owner.subscriptions] == ['/cell_clock']   # rclpy's own, remapped
    listener = TopicListener(owner, [], sim_clock=True)
    try:
        assert list(owner.subscriptions) == []
        assert [s.topic_name for s in listener.node.subscriptions] == ['/cell_clock']
    finally:
        listener.close()
        owner.destroy_node()


def test_without_use_sim_time_the_owner_keeps_its_clock_and_the_listener_takes_no_clock(ros_context):
    from rclpy.node import Node

    from dual_arm_sim.ros.listener import TopicListener

    owner = Node('walltimed', context=ros_context)
    listener = TopicListener(owner, [], sim_clock=True)
    try:
        assert list(listener.node.subscriptions) == [] and list(owner.subscriptions) == []
        assert owner.get_clock().ros_time_is_active is False
    finally:
        listener.close()
        owner.destroy_node()

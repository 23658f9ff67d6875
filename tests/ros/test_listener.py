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

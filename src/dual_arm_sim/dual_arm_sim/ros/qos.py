"""The suite's QoS profiles, defined once for every node (ROS_NOTES: a latched state topic is
RELIABLE + TRANSIENT_LOCAL, and its subscribers must ask for TRANSIENT_LOCAL too)."""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy


def latched_qos(depth: int = 1) -> QoSProfile:
    """Reliable, transient-local, KEEP_LAST(depth): a late subscriber gets the last `depth` samples."""
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)

"""The suite's ROS 2 nodes: each translates messages to core types and wires callbacks (no algorithms)."""

"""Cooperative mTSP scheduling of a dual-arm cell: core, methods, learning, tools and the ROS layer."""

"""Simulated dual-arm cell: kinematics, collisions, scenarios and the motion-planning oracle."""

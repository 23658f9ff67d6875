# Second dual-arm cell: two Franka Emika Panda (7 axes, with hand) facing each other across a table.
# Same world frame as cell.yaml: table centre on the z axis, table top at z = 0, left arm on -x
# looking +x, right arm on +x looking -x. SI units (m, rad, s).
#
# Limits: position and velocity limits come from pybullet_data's URDF (2.175 rad/s on joints 1-4,
# 2.61 rad/s on 5-7, Franka's datasheet values). URDFs carry no acceleration limits, so they are set
# here at 30 % of the datasheet maxima (15, 7.5, 10, 12.5, 15, 20, 20 rad/s^2), the share of its
# maximum the default cell gives the xArm6.
# Home: Franka's "ready" pose, hand pointing down. The fingertip frame: the URDF's panda_grasptarget
# sits between the finger pads; tcp_offset_xyz puts the frame 0.105 m along panda_hand's z axis, the
# fingertips' lowest point (the hand's fingers are kept closed: the gripper is not simulated).
# Select it with cell_config:=<this file> on every node, `dual-arm-eval --cell-config`, and
# `dual-arm-calibrate --cell-config` to make its models.
arms:
  - &arm
    name: left
    urdf: pybullet_data://franka_panda/panda.urdf
    base_xyz: [-0.6, 0.0, 0.0]
    base_yaw_rad: 0.0
    joints: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5, panda_joint6, panda_joint7]
    home_q: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
    ee_link: panda_hand
    tcp_offset_xyz: [0.0, 0.0, 0.105]
    acceleration_limits: [4.5, 2.25, 3.0, 3.75, 4.5, 6.0, 6.0]
  - <<: *arm
    name: right
    base_xyz: [0.6, 0.0, 0.0]
    base_yaw_rad: 3.141592653589793
table:
  centre_xy: [0.0, 0.0]
  size_xy: [1.6, 1.0]
  top_z_m: 0.0
  thickness_m: 0.05
box_region: {x_min: -0.3, x_max: 0.3, y_min: -0.4, y_max: 0.4}
box_size_m: [0.04, 0.04, 0.04]
approach_height_m: 0.05
safety_distance_m: 0.1
collision_margin_m: 0.0

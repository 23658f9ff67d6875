# Dual-arm cell: two UFactory xArm6 (with gripper) facing each other across a table.
# World frame: table centre on the z axis, table top at z = 0, left arm on -x looking +x,
# right arm on +x looking -x. SI units (m, rad, s).
#
# Limits: joint position and velocity limits come from the URDF (velocity 3.14 rad/s on every
# joint, the xArm6's rated 180 deg/s). URDFs carry no acceleration limits, so they are set here:
# 6 rad/s^2 on every joint (well below the xArm6's 20 rad/s^2 maximum, a comfortable working value).
# The fingertip frame: the URDF has no fingertip link, so tcp_offset_xyz puts it 0.165 m along
# link6's z axis, the lowest point of the open fingers (measured from the finger collision meshes).
arms:
  - &arm
    name: left
    urdf: pybullet_data://xarm/xarm6_with_gripper.urdf
    base_xyz: [-0.475, 0.0, 0.0]
    base_yaw_rad: 0.0
    joints: [joint1, joint2, joint3, joint4, joint5, joint6]
    home_q: [0.0, -0.87, -0.99, 0.0, 1.86, 0.0]
    ee_link: link6
    tcp_offset_xyz: [0.0, 0.0, 0.165]
    acceleration_limits: [6.0, 6.0, 6.0, 6.0, 6.0, 6.0]
  - <<: *arm
    name: right
    base_xyz: [0.475, 0.0, 0.0]
    base_yaw_rad: 3.141592653589793
table:
  centre_xy: [0.0, 0.0]
  size_xy: [1.4, 1.0]
  top_z_m: 0.0
  thickness_m: 0.05
# Geometry tuned with bench/bench_sim.py (1,000 random joint actions, n = 10): bases 0.95 m apart;
# 50% of the box region is reachable by both arms, 100% by at least one. 17% of random joint
# actions (51% of those where both arms take tasks they reach) have a straight joint-space motion
# that collides arm-with-arm. Staggering the bases sideways (0.15-0.2 m) or moving them to 0.9 or
# 1.0 m apart changed that 51% by less than the noise and cost reach (see the issue notes).
# 4 cm cubes so that n = 40 tasks (80 disjoint footprints) fit the region.
box_region: {x_min: -0.3, x_max: 0.3, y_min: -0.4, y_max: 0.4}
box_size_m: [0.04, 0.04, 0.04]
approach_height_m: 0.05
safety_distance_m: 0.1
collision_margin_m: 0.0

<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dual_arm_scheduler</name>
  <version>0.1.0</version>
  <description>Cooperative mTSP scheduling of two synchronized arms: the learned cost predictor, the attention-based RL allocator, classical baselines, the online planning loop with step-back, and the scheduler, executor, cost_predictor, bringup and recorder nodes.</description>
  <maintainer email="maintainers@dual-arm-scheduler.org">Dual-arm scheduler maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>dual_arm_msgs</exec_depend>
  <exec_depend>dual_arm_sim</exec_depend>
  <exec_depend>action_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- torch, ortools, networkx, rosbags, tqdm, matplotlib, imageio: pip (requirements/python.in) -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

cmake_minimum_required(VERSION 3.16)
project(dual_arm_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ObjectTask.msg"
  "msg/ArmState.msg"
  "msg/WorkspaceState.msg"
  "msg/CostMatrix.msg"
  "msg/JointAction.msg"
  "msg/Schedule.msg"
  "msg/ExecutedJointAction.msg"
  "srv/PredictCosts.srv"
  "srv/PredictCostTables.srv"
  "srv/PlanSchedule.srv"
  "srv/LoadScenario.srv"
  "action/ExecuteJointAction.action"
  "action/Rearrange.action"
  DEPENDENCIES builtin_interfaces geometry_msgs std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()

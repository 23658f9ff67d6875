# The whole cell: every task with its status, and both arms (latched on /workspace/state).

std_msgs/Header header  # stamp = time of the last change; frame_id = world frame
ObjectTask[] tasks      # every task of the scenario, DONE ones included
ArmState[] arms         # exactly two: index 0 = left, index 1 = right

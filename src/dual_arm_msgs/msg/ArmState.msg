# The state of one arm as the scheduler needs it.

string name                 # "left" or "right"
string[] joint_names        # prefixed with the arm name: left_joint1, ...
float64[] positions         # joint positions [rad], same order as joint_names
geometry_msgs/Pose ee_pose  # fingertip pose in the world frame [m]
int32 holding               # id of the task whose box the gripper holds, -1 = none
int32 location              # id of the task whose place pose the arm rests at, -1 = home

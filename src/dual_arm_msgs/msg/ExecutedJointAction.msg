# One joint action as the executor executed it, published on executor/executed_joint_actions
# (RELIABLE, TRANSIENT_LOCAL, depth 1000) when its goal ends, so that a run's cost can be rebuilt
# from its bag. Stamps are on the cell's clock (/clock when the simulator runs the cell).

std_msgs/Header header               # stamp: when the goal ended
JointAction action
bool success
int32 error_code                     # ExecuteJointAction's result codes
string[] phase_names                 # transit, grasp, transfer, release: those that ran, in order
builtin_interfaces/Time[] phase_starts
builtin_interfaces/Time[] phase_ends
float64 duration                     # measured motion time (transit + transfer) [s] = the result's duration
float64 gripper_duration             # measured grasp + release time [s]
float64 planned_duration             # the executed trajectories' planned durations [s]

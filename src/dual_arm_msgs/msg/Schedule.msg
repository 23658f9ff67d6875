# A sequence of joint actions that completes a rearrangement.

std_msgs/Header header
JointAction[] steps    # in execution order
float64 predicted_cost # sum of predicted transit and transfer durations plus return home [s]
float64 planning_time  # wall-clock time spent planning [s]
string method          # allocator that produced it: rl, greedy, matching, exact, mtsp (+ "+ls")

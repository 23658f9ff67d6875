# The cooperative cost matrix of one state: (n+1) x (n+1) cells, row-major.
# Row = the LEFT arm's choice, column = the RIGHT arm's choice.
# Index 0..n-1 = a pending or done task (see task_ids), index n = idle.
# Cell (r, c) is at r * size + c in each array.

std_msgs/Header header  # stamp of the WorkspaceState the matrix was computed from
uint32 size             # n + 1
int32[] task_ids        # [size]: index -> task id; -1 for the idle index (the last one)
float32[] transit       # [size*size]: duration [s] of both arms moving to their pick poses (c_mv)
float32[] transfer      # [size*size]: duration [s] of both arms carrying to their place poses (c_tf)
bool[] feasible         # [size*size]: the global mask (learned feasibility AND the hard rules)
float32 return_home     # duration [s] of both arms moving home from the current configurations (c_rt)
bool return_home_feasible

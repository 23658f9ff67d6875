# One box to move: from its pick pose to its place pose (REP 103: metres, quaternions).

uint8 PENDING=0  # not yet taken by an arm
uint8 ACTIVE=1   # held or being moved by an arm
uint8 DONE=2     # released at its place pose

uint32 id                      # unique within a WorkspaceState; what schedules and goals refer to
geometry_msgs/Pose pick_pose   # box centre where it starts, in the world frame [m]
geometry_msgs/Pose place_pose  # box centre where it must end, in the world frame [m]
geometry_msgs/Vector3 size     # box edge lengths x, y, z [m]
uint8 status                   # PENDING, ACTIVE or DONE

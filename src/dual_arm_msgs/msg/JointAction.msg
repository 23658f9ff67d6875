# One synchronized step: each arm takes one task or idles; both start and finish together.

int32 IDLE=-1

int32 left_task             # task id for the left arm, IDLE = -1
int32 right_task            # task id for the right arm, IDLE = -1
float32 predicted_transit   # predicted transit duration c_mv [s] (0 when unknown)
float32 predicted_transfer  # predicted transfer duration c_tf [s] (0 when unknown)

# Validity check of one limb's pose against the learned joint limits.

# Limb name: left_arm, right_arm, left_leg or right_leg.
string limb
# Names of the limb's joints, in the order of positions and gradient.
string[] joint_names
# Joint angles in radians, in joint_names order.
float64[] positions
# True if positions lie inside the limb's training box (the box constraint).
bool in_box
# Constraint value C(q), in [-0.5, 0.5]; positive inside the learned limits.
float64 value
# True if the pose is valid: in_box and value > 0.
bool valid
# Gradient dC/dq (per radian), in joint_names order; empty unless asked for.
float64[] gradient

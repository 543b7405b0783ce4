# Validity check of one limb's pose against the learned joint limits.

# Limb name: left_arm, right_arm, left_leg or right_leg.
string limb
# Names of the limb's joints, in the order of positions and gradient.
string[] joint_names
# Joint angles in radians, in joint_names order.
float64[] positions
# True if positions lie inside the limb's training box (the box constraint).
bool in_box
# C(q): the signed distance from the pose to the learned limit, in radians of joint space (Euclidean over
# the limb's joints, full-circle joints on the circle); positive inside the limits.
float64 value
# True if the pose is valid: in_box and value > 0.
bool valid
# The limb's safety margin, radians: poses with C >= it are valid by the training data at least 99 % of the
# time (the model card's margin survey).
float64 safety_margin
# True if the pose is safe: in_box and value >= safety_margin.
bool safe
# Gradient dC/dq (radians of C per radian), in joint_names order; empty unless asked for.
float64[] gradient

# The learned limits' verdict on one tracked body's joint state: /humans/bodies/<id>/joint_limits, one message for
# every message on /humans/bodies/<id>/joint_states (ROS4HRI, REP-155).

# The header of the joint state judged: its stamp and frame, unchanged.
std_msgs/Header header
# The body id, as in /humans/bodies/<id>/joint_states.
string body_id
# True if every limb checked is valid (LimbCheck.valid).
bool valid
# True if every limb checked is safe (LimbCheck.safe: at or beyond its safety margin).
bool safe
# One check per limb found in the joint state, in the URDF's joint names and values (gradient dC/dq_urdf, if the
# node's bodies.with_gradient is set).
LimbCheck[] limbs

# The links of each limb in the ROS4HRI human model (human_description 1.0.1, human-tpl.xacro; REP-155),
# for the URDF limb maps of human_limits_ros.urdf (docs/urdf.md):
#   load_links("config/ros4hri_links.yaml", id="b1").limb_map(urdf, "left_arm")
# {id} is the body id, as in /humans/bodies/<id>/joint_states and the model's joint names (l_elbow_<id>).
# The arms hang from torso_{id}, the legs from body_{id}: the waist joint between the two is read by no limb.
# The legs have no ankle joints and no foot or toe link: their ankle DOFs are held (UrdfLimb.held).
body_axes: {forward: x, left: y, up: z}  # REP-103, the model's own frames
limbs:
  left_arm: {torso: "torso_{id}", upper: "l_shoulder_{id}", lower: "l_elbow_{id}", end: "l_wrist_{id}"}
  right_arm: {torso: "torso_{id}", upper: "r_shoulder_{id}", lower: "r_elbow_{id}", end: "r_wrist_{id}"}
  left_leg: {torso: "body_{id}", upper: "l_hip_{id}", lower: "l_knee_{id}", end: "l_ankle_{id}"}
  right_leg: {torso: "body_{id}", upper: "r_hip_{id}", lower: "r_knee_{id}", end: "r_ankle_{id}"}

# The links of test/data/isb_human.urdf (ISB segment frames: x forward, y up, z to the right).
body_axes: {forward: x, left: -z, up: y}
limbs:
  left_arm: {torso: thorax, upper: humerus_l, lower: ulna_l, end: hand_l}
  right_arm: {torso: thorax, upper: humerus_r, lower: ulna_r, end: hand_r}
  left_leg: {torso: pelvis, upper: femur_l, lower: shank_l, end: foot_l, toe: toe_l}
  right_leg: {torso: pelvis, upper: femur_r, lower: shank_r, end: foot_r, toe: toe_r}

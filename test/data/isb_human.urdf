<?xml version="1.0"?>
<!--
  A second URDF human for test/test_urdf.py, written for this project (Apache-2.0 like the rest of it).
  Its conventions differ from human_limits_ros's and from ROS4HRI's on purpose:
  - segment frames after the ISB recommendations: x forward, y up, z to the right (so the torso links need
    body_axes = {forward: x, left: -z, up: y});
  - zero is a T-pose: the arms stretched sideways, elbows at a 0.17 rad carrying angle, feet pointing forward
    and a little down;
  - shoulders are Euler triples plane of elevation (y), elevation (x), axial rotation (about the humerus),
    hips flexion (z), adduction (x), rotation (y), with small fixed offsets between the joints and rotated
    segment frames;
  - two-DOF elbows (flexion, then pronation about the forearm) and knees (flexion, then tibial rotation),
    two-DOF ankles (talocrural, then an oblique subtalar axis) with foot and toe links, a wrist joint;
  - a lumbar joint triple between the legs' torso (pelvis) and the arms' (thorax), and one continuous joint
    (the right shoulder's plane of elevation).
-->
<robot name="isb_human">
  <link name="pelvis"/>
  <link name="lumbar_1"/>
  <link name="lumbar_2"/>
  <link name="thorax"/>
  <joint name="lumbar_flexion" type="revolute">
    <parent link="pelvis"/><child link="lumbar_1"/>
    <origin xyz="0 0.1 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.5" upper="0.9" effort="100" velocity="1"/>
  </joint>
  <joint name="lumbar_bending" type="revolute">
    <parent link="lumbar_1"/><child link="lumbar_2"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.4" upper="0.4" effort="100" velocity="1"/>
  </joint>
  <joint name="lumbar_rotation" type="revolute">
    <parent link="lumbar_2"/><child link="thorax"/>
    <origin xyz="0 0.3 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-0.6" upper="0.6" effort="100" velocity="1"/>
  </joint>

  <!-- left arm (left is -z) -->
  <link name="clavicle_l"/>
  <link name="shoulder_l_1"/>
  <link name="shoulder_l_2"/>
  <link name="humerus_l"/>
  <link name="ulna_l"/>
  <link name="radius_l"/>
  <link name="hand_l"/>
  <link name="fingertips_l"/>
  <joint name="sternoclavicular_l" type="fixed">
    <parent link="thorax"/><child link="clavicle_l"/>
    <origin xyz="0.02 0.10 -0.03" rpy="0 0 0"/>
  </joint>
  <joint name="shoulder_l_plane" type="revolute">
    <parent link="clavicle_l"/><child link="shoulder_l_1"/>
    <origin xyz="-0.01 0.02 -0.15" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.2" upper="0.8" effort="100" velocity="1"/>
  </joint>
  <joint name="shoulder_l_elevation" type="revolute">
    <parent link="shoulder_l_1"/><child link="shoulder_l_2"/>
    <origin xyz="0 0 -0.01" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-1.7" upper="1.3" effort="100" velocity="1"/>
  </joint>
  <joint name="shoulder_l_rotation" type="revolute">
    <parent link="shoulder_l_2"/><child link="humerus_l"/>
    <origin xyz="0 0 -0.01" rpy="1.5707963267948966 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.4" upper="1.4" effort="100" velocity="1"/>
  </joint>
  <joint name="elbow_l_flexion" type="revolute">
    <parent link="humerus_l"/><child link="ulna_l"/>
    <origin xyz="0 -0.29 0" rpy="0.17 0 0"/><axis xyz="0 0 1"/>
    <limit lower="0" upper="2.4" effort="100" velocity="1"/>
  </joint>
  <joint name="pronation_l" type="revolute">
    <parent link="ulna_l"/><child link="radius_l"/>
    <origin xyz="0 -0.02 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.5" effort="100" velocity="1"/>
  </joint>
  <joint name="wrist_l_flexion" type="revolute">
    <parent link="radius_l"/><child link="hand_l"/>
    <origin xyz="0 -0.25 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1.2" upper="1.0" effort="100" velocity="1"/>
  </joint>
  <joint name="fingers_l" type="fixed">
    <parent link="hand_l"/><child link="fingertips_l"/>
    <origin xyz="0 -0.18 0" rpy="0 0 0"/>
  </joint>

  <!-- right arm (right is +z): not the left's mirror image joint for joint -->
  <link name="clavicle_r"/>
  <link name="shoulder_r_1"/>
  <link name="shoulder_r_2"/>
  <link name="humerus_r"/>
  <link name="ulna_r"/>
  <link name="radius_r"/>
  <link name="hand_r"/>
  <joint name="sternoclavicular_r" type="fixed">
    <parent link="thorax"/><child link="clavicle_r"/>
    <origin xyz="0.02 0.10 0.03" rpy="0 0 0"/>
  </joint>
  <joint name="shoulder_r_plane" type="continuous">
    <parent link="clavicle_r"/><child link="shoulder_r_1"/>
    <origin xyz="-0.01 0.02 0.15" rpy="0 0 0"/><axis xyz="0 1 0"/>
  </joint>
  <joint name="shoulder_r_elevation" type="revolute">
    <parent link="shoulder_r_1"/><child link="shoulder_r_2"/>
    <origin xyz="0 0 0.01" rpy="0 0 0"/><axis xyz="-1 0 0"/>
    <limit lower="-1.7" upper="1.3" effort="100" velocity="1"/>
  </joint>
  <joint name="shoulder_r_rotation" type="revolute">
    <parent link="shoulder_r_2"/><child link="humerus_r"/>
    <origin xyz="0 0 0.01" rpy="-1.5707963267948966 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-1.4" upper="1.4" effort="100" velocity="1"/>
  </joint>
  <joint name="elbow_r_flexion" type="revolute">
    <parent link="humerus_r"/><child link="ulna_r"/>
    <origin xyz="0 -0.29 0" rpy="-0.17 0 0"/><axis xyz="0 0 1"/>
    <limit lower="0" upper="2.4" effort="100" velocity="1"/>
  </joint>
  <joint name="pronation_r" type="revolute">
    <parent link="ulna_r"/><child link="radius_r"/>
    <origin xyz="0 -0.02 0" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-1.5" upper="1.5" effort="100" velocity="1"/>
  </joint>
  <joint name="wrist_r_flexion" type="revolute">
    <parent link="radius_r"/><child link="hand_r"/>
    <origin xyz="0 -0.25 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1.2" upper="1.0" effort="100" velocity="1"/>
  </joint>

  <!-- left leg (left is -z) -->
  <link name="hip_l_1"/>
  <link name="hip_l_2"/>
  <link name="femur_l"/>
  <link name="shank_l"/>
  <link name="shank_l_rotated"/>
  <link name="talus_l"/>
  <link name="foot_l"/>
  <link name="toe_l"/>
  <joint name="hip_l_flexion" type="revolute">
    <parent link="pelvis"/><child link="hip_l_1"/>
    <origin xyz="-0.03 -0.07 -0.09" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.5" upper="2.1" effort="100" velocity="1"/>
  </joint>
  <joint name="hip_l_adduction" type="revolute">
    <parent link="hip_l_1"/><child link="hip_l_2"/>
    <origin xyz="0 -0.005 0" rpy="0 0 0"/><axis xyz="-1 0 0"/>
    <limit lower="-0.8" upper="0.4" effort="100" velocity="1"/>
  </joint>
  <joint name="hip_l_rotation" type="revolute">
    <parent link="hip_l_2"/><child link="femur_l"/>
    <origin xyz="0 0 0" rpy="0 0.1 0"/><axis xyz="0 1 0"/>
    <limit lower="-0.7" upper="0.7" effort="100" velocity="1"/>
  </joint>
  <joint name="knee_l_flexion" type="revolute">
    <parent link="femur_l"/><child link="shank_l"/>
    <origin xyz="0 -0.42 0" rpy="0 0 0"/><axis xyz="0 0 -1"/>
    <limit lower="0" upper="2.4" effort="100" velocity="1"/>
  </joint>
  <joint name="knee_l_rotation" type="revolute">
    <parent link="shank_l"/><child link="shank_l_rotated"/>
    <origin xyz="0 -0.01 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-0.5" upper="0.5" effort="100" velocity="1"/>
  </joint>
  <joint name="ankle_l_flexion" type="revolute">
    <parent link="shank_l_rotated"/><child link="talus_l"/>
    <origin xyz="0 -0.39 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.9" upper="0.5" effort="100" velocity="1"/>
  </joint>
  <joint name="subtalar_l" type="revolute">
    <parent link="talus_l"/><child link="foot_l"/>
    <origin xyz="-0.01 -0.03 0" rpy="0 0 0"/><axis xyz="0.8 0.48 -0.36"/>
    <limit lower="-0.6" upper="0.6" effort="100" velocity="1"/>
  </joint>
  <joint name="toes_l" type="fixed">
    <parent link="foot_l"/><child link="toe_l"/>
    <origin xyz="0.19 -0.05 0.01" rpy="0 0 0"/>
  </joint>

  <!-- right leg (right is +z) -->
  <link name="hip_r_1"/>
  <link name="hip_r_2"/>
  <link name="femur_r"/>
  <link name="shank_r"/>
  <link name="shank_r_rotated"/>
  <link name="talus_r"/>
  <link name="foot_r"/>
  <link name="toe_r"/>
  <joint name="hip_r_flexion" type="revolute">
    <parent link="pelvis"/><child link="hip_r_1"/>
    <origin xyz="-0.03 -0.07 0.09" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.5" upper="2.1" effort="100" velocity="1"/>
  </joint>
  <joint name="hip_r_adduction" type="revolute">
    <parent link="hip_r_1"/><child link="hip_r_2"/>
    <origin xyz="0 -0.005 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.8" upper="0.4" effort="100" velocity="1"/>
  </joint>
  <joint name="hip_r_rotation" type="revolute">
    <parent link="hip_r_2"/><child link="femur_r"/>
    <origin xyz="0 0 0" rpy="0 -0.1 0"/><axis xyz="0 -1 0"/>
    <limit lower="-0.7" upper="0.7" effort="100" velocity="1"/>
  </joint>
  <joint name="knee_r_flexion" type="revolute">
    <parent link="femur_r"/><child link="shank_r"/>
    <origin xyz="0 -0.42 0" rpy="0 0 0"/><axis xyz="0 0 -1"/>
    <limit lower="0" upper="2.4" effort="100" velocity="1"/>
  </joint>
  <joint name="knee_r_rotation" type="revolute">
    <parent link="shank_r"/><child link="shank_r_rotated"/>
    <origin xyz="0 -0.01 0" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-0.5" upper="0.5" effort="100" velocity="1"/>
  </joint>
  <joint name="ankle_r_flexion" type="revolute">
    <parent link="shank_r_rotated"/><child link="talus_r"/>
    <origin xyz="0 -0.39 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.9" upper="0.5" effort="100" velocity="1"/>
  </joint>
  <joint name="subtalar_r" type="revolute">
    <parent link="talus_r"/><child link="foot_r"/>
    <origin xyz="-0.01 -0.03 0" rpy="0 0 0"/><axis xyz="0.8 0.48 0.36"/>
    <limit lower="-0.6" upper="0.6" effort="100" velocity="1"/>
  </joint>
  <joint name="toes_r" type="fixed">
    <parent link="foot_r"/><child link="toe_r"/>
    <origin xyz="0.19 -0.05 -0.01" rpy="0 0 0"/>
  </joint>
</robot>

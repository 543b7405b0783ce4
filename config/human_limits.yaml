# Parameters of the human_limits node (human_limits_ros/parameters.py), all at their defaults.
#   human_limits_node --ros-args --params-file config/human_limits.yaml
# Types are strict: write 1.0, not 1, for a floating-point value. ROS parameter
# files cannot hold an empty list ([] leaves a parameter unset and the node refuses it).
# Parameters marked (start only) are read once; the others may be changed at run time
# (set_parameters), and a bad value is refused with the reason. Each parameter's range and
# description are declared once, in human_limits_ros/parameters.py; a parameter client reads
# them from its descriptor (describe_parameters), and docs/parameters.md explains them.
# "/**/human_limits" matches the node in any namespace (-r __ns:=/robot).
/**/human_limits:
  ros__parameters:
    # Limbs served by ~/check_pose, ~/check_batch, ~/project_pose, ~/solve_ik (start only).
    limbs: [left_arm, right_arm, left_leg, right_leg]
    # Directory holding <limb>.npz and <limb>.json; "" = the networks shipped with the package (start only).
    network_directory: ""
    # Most poses one ~/check_batch request may hold.
    max_batch_size: 100000

    # A human model's URDF (docs/urdf.md): with one, every message uses the URDF's joint
    # names and values instead of joints.* (start only).
    urdf:
      file: ""                # an expanded URDF (xacro files: expand them first); "" = none
      robot_description: ""   # or the URDF's XML text
      links_file: ""          # each limb's links in it; "" = ROS4HRI's, config/ros4hri_links.yaml
      id: ""                  # {id} of the links file: the body id the URDF was expanded with

    # ROS4HRI tracked bodies: /humans/bodies/<id>/joint_states in, .../joint_limits out
    # (human_limits_ros/msg/BodyLimits); needs the URDF of one body (urdf.*).
    bodies:
      enabled: false          # (start only)
      project: false          # also .../joint_states_valid, the state at the safety margin (start only)
      with_gradient: false    # fill each LimbCheck's gradient dC/dq_urdf
      discovery_period: 1.0   # s: how often the ROS graph is searched for bodies (start only)

    # Your joint names per limb, in q order, without a URDF. Every message uses them:
    # services, joint_states and ~/effort_command alike.
    joints:
      left_arm: [left_shoulder_z, left_shoulder_x, left_shoulder_y, left_elbow]
      right_arm: [right_shoulder_z, right_shoulder_x, right_shoulder_y, right_elbow]
      left_leg: [left_hip_z, left_hip_x, left_hip_y, left_knee, left_ankle_x, left_ankle_y]
      right_leg: [right_hip_z, right_hip_x, right_hip_y, right_knee, right_ankle_x, right_ankle_y]

    ik:
      tolerance: 0.01   # m: success when the wrist/heel is this close to the target
      restarts: 8       # starts: the given pose plus the restarts-1 valid anchor poses whose end points lie nearest the target
      bone_lengths:     # m, root to tip: upper arm, forearm / thigh, shank, foot; with a URDF the URDF's (leave these)
        left_arm: [0.30, 0.27]
        right_arm: [0.30, 0.27]
        left_leg: [0.44, 0.42, 0.20]
        right_leg: [0.44, 0.42, 0.20]

    simulate:
      enabled: true                 # (start only)
      limbs: [left_arm]             # each must be among limbs (start only)
      dt: 0.001                     # s, in [0.0001, 0.01] (start only)
      publish_rate: 100.0           # Hz, joint_states; markers at up to 30 Hz, diagnostics at 1 Hz
      gravity: [0.0, -9.81, 0.0]    # m/s^2, body frame, +y up (start only)
      enforce_learned_limits: true  # false = box limits only; ~/set_enforcement sets this too
      margin: 0.0                   # rad: the simulated limbs are held at C >= margin
      max_effort: 200.0             # N m: ~/effort_command values beyond it are rejected
      frame_id: human_limits_body   # frame of ~/markers
      initial_positions:            # rad, q order, inside the training box: start and ~/reset
        left_arm: [0.0, 0.0, 0.0, 0.5]
        right_arm: [0.0, 0.0, 0.0, 0.5]
        left_leg: [0.0, 0.0, 0.0, 0.2, 0.0, 0.0]
        right_leg: [0.0, 0.0, 0.0, 0.2, 0.0, 0.0]
      exploration:                  # random torques (Ornstein-Uhlenbeck) added to the effort command
        enabled: true
        correlation_time: 0.2       # s
        seed: 0                     # limb i of simulate.limbs uses seed + i (start only)
        amplitude:                  # N m, standard deviation per DOF, q order
          left_arm: [8.0, 8.0, 3.0, 5.0]
          right_arm: [8.0, 8.0, 3.0, 5.0]
          left_leg: [25.0, 25.0, 8.0, 12.0, 3.0, 3.0]
          right_leg: [25.0, 25.0, 8.0, 12.0, 3.0, 3.0]

# JVRC-1 humanoid (jrl-umi3218/jvrc_description).
name: jvrc1
description: JVRC-1 virtual humanoid (upper body retargeted, legs held at 0)
urdf:
  - jvrc1/jvrc1.urdf
  - jvrc_description/urdf/jvrc1.urdf
joints:
  - WAIST_Y
  - WAIST_P
  - WAIST_R
  - NECK_Y
  - NECK_R
  - NECK_P
  - R_SHOULDER_P
  - R_SHOULDER_R
  - R_SHOULDER_Y
  - R_ELBOW_P
  - R_ELBOW_Y
  - R_WRIST_R
  - R_WRIST_Y
  - L_SHOULDER_P
  - L_SHOULDER_R
  - L_SHOULDER_Y
  - L_ELBOW_P
  - L_ELBOW_Y
  - L_WRIST_R
  - L_WRIST_Y
links:
  torso: WAIST_R_S
  head: NECK_P_S
  left: {shoulder: L_SHOULDER_Y_S, elbow: L_ELBOW_P_S, wrist: L_WRIST_Y_S}
  right: {shoulder: R_SHOULDER_Y_S, elbow: R_ELBOW_P_S, wrist: R_WRIST_Y_S}
frame: {forward: +x, left: +y, up: +z}
# Joint groups (ros2_control controllers of a ROS 2 JVRC-1 setup; names are this project's choice:
# JVRC-1 ships no ros2_control configuration).
controllers:
  waist_controller: [WAIST_Y, WAIST_P, WAIST_R]
  head_controller: [NECK_Y, NECK_R, NECK_P]
  right_arm_controller: [R_SHOULDER_P, R_SHOULDER_R, R_SHOULDER_Y, R_ELBOW_P, R_ELBOW_Y, R_WRIST_R, R_WRIST_Y]
  left_arm_controller: [L_SHOULDER_P, L_SHOULDER_R, L_SHOULDER_Y, L_ELBOW_P, L_ELBOW_Y, L_WRIST_R, L_WRIST_Y]

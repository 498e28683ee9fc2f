# PAL Robotics TIAGo++ (two 7-DoF arms, lifting torso, pan/tilt head).
name: tiago_dual
description: PAL Robotics TIAGo++ with PAL grippers
# Relative to each search-path folder, tried in order (shared checkout, then example-robot-data).
urdf:
  - tiago_dual/tiago_dual.urdf
  - tiago_description/robots/tiago_dual.urdf
# Retargeting subset, in this fixed order (the order of every joint vector we produce).
joints:
  - torso_lift_joint
  - head_1_joint
  - head_2_joint
  - arm_left_1_joint
  - arm_left_2_joint
  - arm_left_3_joint
  - arm_left_4_joint
  - arm_left_5_joint
  - arm_left_6_joint
  - arm_left_7_joint
  - arm_right_1_joint
  - arm_right_2_joint
  - arm_right_3_joint
  - arm_right_4_joint
  - arm_right_5_joint
  - arm_right_6_joint
  - arm_right_7_joint
# Links playing the human body parts. Shoulder = origin of joint 3 (upper-arm roll axis),
# elbow = joint 4, wrist = joint 6 (wrist flex).
links:
  torso: torso_lift_link
  head: head_2_link
  left: {shoulder: arm_left_3_link, elbow: arm_left_4_link, wrist: arm_left_6_link}
  right: {shoulder: arm_right_3_link, elbow: arm_right_4_link, wrist: arm_right_6_link}
# Axes of the URDF root frame (ROS REP-103: x forward, y left, z up).
frame: {forward: +x, left: +y, up: +z}
# Joint groups = the ros2_control controllers of a real TIAGo++ (PAL's tiago_dual_bringup): the
# ROS 2 bridge sends each group as one trajectory_msgs/JointTrajectory on
# /<controller>/joint_trajectory; summaries report tracking error per group.
controllers:
  torso_controller: [torso_lift_joint]
  head_controller: [head_1_joint, head_2_joint]
  arm_left_controller: [arm_left_1_joint, arm_left_2_joint, arm_left_3_joint, arm_left_4_joint, arm_left_5_joint,
                        arm_left_6_joint, arm_left_7_joint]
  arm_right_controller: [arm_right_1_joint, arm_right_2_joint, arm_right_3_joint, arm_right_4_joint,
                         arm_right_5_joint, arm_right_6_joint, arm_right_7_joint]

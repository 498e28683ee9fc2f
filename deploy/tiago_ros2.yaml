# A real TIAGo++ running ROS 2 with rmw_zenoh: the demo pipeline, with the ROS 2 bridge instead of the
# simulator. The bridge joins the robot's rmw_zenohd as a client (services.ros2.router), sends one
# trajectory_msgs/JointTrajectory per ros2_control controller (torso, head, arm_left, arm_right; see
# echo_model/robots/configs/tiago_dual.yaml) and feeds the robot's /joint_states back to the smoother.
#   echo-hri launch deploy/tiago_ros2.yaml --set services.ros2.router=tcp/tiago-0c:7447
# See docs/robots.md ("A real robot over ROS 2").
namespace: tiago
zenoh:
  mode: peer
  router: tcp/127.0.0.1:7449         # this deployment's own router (ours, not the robot's)
  listen: [tcp/127.0.0.1:0]
  multicast: false
scenes:
  - {id: s0, persons: [p0, p1]}
robot: {name: tiago_dual, stands_in_for: p1}
services:
  router:   {}
  ingest:   {source: "synthetic?n=24&seed=7&duration=6", rate_hz: 30}   # a camera: source: "camera?device=0"
  forecast: {checkpoint: default, device: cpu}
  retarget: {checkpoint: default}
  smooth:   {rate_hz: 100, stale_after_ms: 300, limits: {velocity_scale: 0.5}}   # half speed on hardware
  ros2:
    router: tcp/tiago-0c:7447        # the robot's rmw_zenohd (`ros2 run rmw_zenoh_cpp rmw_zenohd` on the robot)
    distro: humble                   # PAL ships TIAGo++ on Humble: hash segment TypeHashNotSupported
    domain_id: 0
    interface: trajectory            # or `forward` for forward_command_controller (Float64MultiArray)
    rate_hz: 50
    lookahead_ms: 60
  recorder: {out: "recordings/{namespace}-{time}.mcap", chunk_ms: 100}

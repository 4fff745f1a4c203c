# Parameters of the cell's nodes (ros2 --params-file format), used by ros2_ws/launch/cell.yaml.
# In the simulated cell every node runs on the simulator's /clock (use_sim_time), so that joint
# states, finger poses, camera frames and tracked poses share one time base.
sim_node:
  ros__parameters:
    real_time: true
    physics: nominal
    camera_width: 640
    camera_height: 480
    camera_rate: 15.0
    firmware_transport: pty
    spawn_object: true
katana_driver_node:
  ros__parameters:
    use_sim_time: true
    joint_state_rate_hz: 100.0
planner_node:
  ros__parameters:
    use_sim_time: true
tracker_node:
  ros__parameters:
    use_sim_time: true
    auto_initialize: true
predictor_node:
  ros__parameters:
    use_sim_time: true

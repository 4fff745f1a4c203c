# Parameters of the cell's nodes (ros2 --params-file format), used by ros2_ws/launch/cell.yaml.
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
    joint_state_rate_hz: 100.0
tracker_node:
  ros__parameters:
    auto_initialize: true

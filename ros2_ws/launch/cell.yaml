# The whole cell for `pushcell launch ros2_ws/launch/cell.yaml` (a stand-in for ros2 launch).
# Parameters live in src/pushcell_bringup/config/cell.yaml; per-run values (the firmware's pty
# link, the predictor model) come from the environment, with defaults set by the caller
# (pushcell demo sets PUSHCELL_MODEL; ROS_DOMAIN_ID keeps parallel cells apart).
nodes:
  - name: sim_node
    package: sim_bridge
    executable: sim_node
    parameter_files: [package://pushcell_bringup/config/cell.yaml]
    parameters:
      firmware_device_link: /tmp/pushcell-katana-${ROS_DOMAIN_ID}
    ready_pattern: "DEVICE "
  - name: katana_driver_node
    package: katana_driver
    executable: katana_driver_node
    parameter_files: [package://pushcell_bringup/config/cell.yaml]
    parameters:
      port: /tmp/pushcell-katana-${ROS_DOMAIN_ID}
  - name: planner_node
    package: push_planner
    executable: planner_node
    parameter_files: [package://pushcell_bringup/config/cell.yaml]
  - name: tracker_node
    package: object_tracker
    executable: tracker_node
    parameter_files: [package://pushcell_bringup/config/cell.yaml]
  - name: predictor_node
    package: poe_predictor
    executable: predictor_node
    parameter_files: [package://pushcell_bringup/config/cell.yaml]
    parameters:
      model_path: ${PUSHCELL_MODEL}
  - name: health
    package: pushcell_common
    executable: pushcell
    arguments: [health, --timeout, "120",
                --topics, /clock, /camera/image_raw, /camera/camera_info, /joint_states, /sim/joint_states,
                /sim/object_pose,
                --services, /sim/reset, /sim/spawn_object, /driver/stop, /planner/plan_path, /planner/plan_push,
                /tracker/initialize, /predictor/predict_push,
                --actions, /driver/execute_trajectory]
    oneshot: true

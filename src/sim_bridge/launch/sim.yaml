# pushcell launch share/sim_bridge/launch/sim.yaml : the simulated cell alone (firmware on a pty).
nodes:
  - package: sim_bridge
    executable: sim_node
    name: sim
    parameters:
      real_time: true
      camera_width: 640
      camera_height: 480
      camera_rate: 15.0
      firmware_transport: pty
    ready_pattern: "sim_node ready"

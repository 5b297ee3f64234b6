# The virtual LPRF: the simulated camera (thesis rig, 648x486 binned) and the MARS 8 simulator on a pty,
# with the table, tracker, calibration, reconstruction and inspection nodes. `lprf up` (and src/lprf_bringup/launch/lprf.launch.py)
# read this file; the nodes' parameters are in the ROS 2 parameter file it names.
description: virtual LPRF (simulated camera, MARS 8 simulator on a pty)
parameters: sim.params.yaml
# Helpers are processes that are not ROS nodes (here the controller's stand-in); they start first, and a
# node that needs one waits for its ready line.
helpers:
  mars8_sim:
    command: [-m, lprf_table.mars8_sim, --serve, --link, "${run_dir}/ttyMARS8"]
    ready: MARS 8 simulator on
nodes:
  camera:
    module: lprf_camera.node
  table:
    module: lprf_table.node
    needs: [mars8_sim]
    set: {port: "${run_dir}/ttyMARS8"}
  tracker:
    module: lprf_tracker.node
  calibration:
    module: lprf_calibration.node
    set: {session_dir: "${output_dir}/calibration_session", allowed_roots: ["${output_dir}"]}
  reconstruction:
    module: lprf_reconstruction.node
    set: {scan.output_dir: "${output_dir}/scans", allowed_roots: ["${output_dir}"]}
  inspection:
    module: lprf_inspection.node
    set: {allowed_roots: ["${output_dir}"]}

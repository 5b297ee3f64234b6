# A real rig: a Basler camera (pypylon) and the PiKRON MARS 8 on a serial port. Copy this file and its
# parameter file to make your own profile (`lprf up my_rig.yaml`); `devices` are checked before anything
# starts, so a missing controller or camera is reported at once.
description: Basler camera and PiKRON MARS 8 rotary table
parameters: hardware.params.yaml
devices:
  - path: /dev/ttyUSB0
    what: the MARS 8 controller's serial port, the table node's port
nodes:
  camera:
    module: lprf_camera.node
  table:
    module: lprf_table.node
    set: {port: /dev/ttyUSB0}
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

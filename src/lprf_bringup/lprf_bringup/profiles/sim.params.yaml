# Parameters of the `sim` profile's nodes, in the ROS 2 parameter-file format (`--params-file`).
# Paths that depend on the run (the pty, the output folder) are set by the profile, not here.
/**/lprf_camera:
  ros__parameters:
    backend: sim
    sim_scene: cube
    sim_scale: 0.25
    frame_rate: 10.0
    laser_off_every: 3           # a laser-off frame now and then: the tracker subtracts it in step scans
/**/lprf_table:
  ros__parameters:
    speed_deg_s: 90.0
    acceleration_deg_s2: 360.0
/**/lprf_tracker:
  ros__parameters:
    # The tracker's default: at 20 DN the cube's dim top face at 648x486 loses nearly all its points and
    # the evaluation cannot find it; laser-off subtraction keeps ambient-lit edges out of step scans.
    min_peak: 15.0
/**/lprf_calibration:
  ros__parameters:
    board_cols: 12
    board_rows: 9
    square_mm: 15.0
/**/lprf_reconstruction:
  ros__parameters:
    frame: camera
    board_thickness_mm: 3.0      # the virtual board lying on the table for the axis step
    scan.settle_s: 0.2
    scan.laser_off: true
    scan.volume_radius_mm: 130.0
    scan.volume_height_mm: 120.0

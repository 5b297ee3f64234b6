# Parameters of the `hardware` profile's nodes, in the ROS 2 parameter-file format (`--params-file`).
/**/lprf_camera:
  ros__parameters:
    backend: pylon
    device: ""
    frame_rate: 14.0
    pixel_format: mono8
/**/lprf_table:
  ros__parameters:
    backend: mars8
    counts_per_rev: 10000
    speed_deg_s: 30.0
    acceleration_deg_s2: 60.0
/**/lprf_tracker:
  ros__parameters:
    min_peak: 20.0
/**/lprf_calibration:
  ros__parameters:
    board_cols: 8
    board_rows: 7
    square_mm: 35.0
/**/lprf_reconstruction:
  ros__parameters:
    frame: camera

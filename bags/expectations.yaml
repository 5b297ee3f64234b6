# What replaying each committed bag into the running graph must give (src/lprf_reconstruction/test/
# test_bag_replay.py). The bags come from tools/make_bags.sh; accuracy is against the simulator's truth.
sim_cube_lines:
  cuts: 36                          # one cloud per LaserLine: none lost
  rms_to_true_surface_mm: 0.08      # the cube and the table top, the simulator's exact calibration
  beyond_half_mm_fraction: 0.005
  volume_radius_mm: 130.0           # the table top farther out is not part of the cube scene's truth
sim_calibration:                    # src/lprf_calibration/test/test_calibration_bag_replay.py
  camera_views_used: 20             # every camera view's board found
  # The limits of `make demo` at the same 648x486 (lprf_bringup.demo.ground_truth_summary), against the truth.
  focal_length_error_percent: 0.2
  laser_plane_normal_error_deg: 0.1
  table_axis_direction_error_deg: 0.1
  table_axis_position_error_mm: 0.4

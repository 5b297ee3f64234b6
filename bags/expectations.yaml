# What replaying each committed bag into the running graph must give (src/lprf_reconstruction/test/
# test_bag_replay.py). The bags come from tools/make_bags.sh; accuracy is against the simulator's truth.
sim_cube_lines:
  cuts: 36                          # one cloud per LaserLine: none lost
  rms_to_true_surface_mm: 0.08      # the cube and the table top, the simulator's exact calibration
  beyond_half_mm_fraction: 0.005
  volume_radius_mm: 130.0           # the table top farther out is not part of the cube scene's truth

"""Calibration of camera intrinsics, laser plane and table axis. Filled by the calibration issue."""

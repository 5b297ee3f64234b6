"""Calibration of camera intrinsics, laser plane and table axis."""

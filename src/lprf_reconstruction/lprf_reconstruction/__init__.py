"""Triangulation, scans, export and precision evaluation. Filled by the reconstruction issue."""

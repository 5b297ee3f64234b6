"""Triangulation, scans, export and precision evaluation."""

"""Triangulation, scans and export."""

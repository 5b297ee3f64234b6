"""Rotary table: drivers (PiKRON MARS 8 over serial) and the table node."""

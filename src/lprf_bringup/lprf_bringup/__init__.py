"""Bringing the lprf node set up: `lprf up` and its profiles, the launch file, the demo, the RViz config and
the Foxglove live view."""

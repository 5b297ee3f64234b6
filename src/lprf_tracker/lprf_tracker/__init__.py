"""Sub-pixel laser line tracker: the core detect() and the tracker node. Filled by the tracker issue."""

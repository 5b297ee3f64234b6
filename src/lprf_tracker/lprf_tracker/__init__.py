"""Sub-pixel laser line tracker: `detect(image, config)` (pure numpy) and the tracker node."""
from .core import LinePoints, TrackerConfig, TrackerError, detect

__all__ = ["LinePoints", "TrackerConfig", "TrackerError", "detect"]

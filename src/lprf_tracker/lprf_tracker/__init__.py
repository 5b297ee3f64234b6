"""Sub-pixel laser line tracker: `detect(image, config)` (pure numpy) and the tracker node."""

from .core import AUTO_READ_NOISE, AUTO_SHOT_NOISE, AUTO_WINDOW, LinePoints, TrackerConfig, TrackerError, Tuning, detect

__all__ = [
    "AUTO_READ_NOISE",
    "AUTO_SHOT_NOISE",
    "AUTO_WINDOW",
    "LinePoints",
    "TrackerConfig",
    "TrackerError",
    "Tuning",
    "detect",
]

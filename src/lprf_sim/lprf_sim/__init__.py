"""The virtual LPRF: renders what the camera of a laser plane range finder sees, with exact ground truth."""

from . import scene
from .camera import PinholeCamera, SimParameterError
from .render import Frame, Renderer
from .rig import Rig

__all__ = ["PinholeCamera", "SimParameterError", "Frame", "Renderer", "Rig", "scene"]

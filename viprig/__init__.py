"""ViP-Rig: visual-prompted controllable rigging (skeleton generation + skinning prediction)."""

from .errors import RigError
from .mesh import Normalization, load_mesh
from .rig import Rig
from .skeleton import Skeleton

__all__ = ["RigError", "Normalization", "Rig", "Skeleton", "load_mesh"]

"""torchtrack: markerless 3D human motion tracking from one monocular video.

Batched PyTorch modules after Zou et al. (2008): a 16-joint skeleton with a cardboard
appearance model, a camera whose scale varies with depth, inverse and forward kinematics,
colour-histogram matching and a particle filter.
"""
__version__ = "0.1.0"

from .errors import UserError  # noqa: F401
from .skeleton import JOINTS, PARENTS, SEGMENTS  # noqa: F401

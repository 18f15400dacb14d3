"""Classic geometry-only skinning baselines run in the same harness as the model (DESIGN §7).

Both return per-joint weights in the project's convention (joint j owns the segments from j to
its children; a leaf owns its point), rows summing to 1.
"""

from .bone_heat import bone_heat_weights
from .geodesic_prior import geodesic_prior, prior_weights
from .gvb import gvb_weights
from .priors import PRIOR_KINDS, skinning_prior

__all__ = ["PRIOR_KINDS", "bone_heat_weights", "geodesic_prior", "gvb_weights", "prior_weights", "skinning_prior"]

"""gpd-jax: General Particle Dynamics — differentiable nonlocal solid mechanics on JAX."""

from . import bonds, geometry, kernels, neighbours, operators
from .bonds import Bonds
from .geometry import Particles, grid, plate_with_hole
from .neighbours import NeighbourList
from .operators import (
    deformation_gradient,
    influence,
    interaction,
    kernel_gradient,
    nonlocal_adjoint,
    nonlocal_divergence,
    nonlocal_gradient,
    shape_tensor,
    sph_correction,
    sph_deformation_gradient,
)

__version__ = "0.1.0"

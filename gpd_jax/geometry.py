"""Reference particle clouds: positions and volumes in the undeformed configuration."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._checks import finite_array, float_dtype, is_concrete, positive


class Particles(eqx.Module):
    """Material points of a body in the reference configuration.

    Attributes:
        x: positions, shape (N, d) with d in {1, 2, 3} [m].
        volume: particle volumes, shape (N,) [m^d, or m^3 in 2-D when a thickness is
            folded in]. These are the quadrature weights of every bond sum.
        spacing: nominal particle spacing Δx [m]; sets the partial-volume layer of the
            neighbour search and the horizon ratio m = δ/Δx.
    """

    x: Float[Array, "N d"]
    volume: Float[Array, " N"]
    spacing: float = eqx.field(static=True)

    def __init__(self, x, volume, spacing):
        self.x = jnp.asarray(x)
        self.volume = jnp.asarray(volume, dtype=self.x.dtype)
        self.spacing = float(spacing)

    def __check_init__(self):
        if self.x.ndim != 2 or self.x.shape[1] not in (1, 2, 3):
            raise ValueError(f"x must have shape (N, d) with d in 1, 2, 3; got shape {self.x.shape}")
        if self.x.shape[0] == 0:
            raise ValueError("x must hold at least one particle; got an empty particle set (N = 0)")
        if self.volume.shape != (self.x.shape[0],):
            raise ValueError(
                f"volume must have shape (N,) = ({self.x.shape[0]},) to match x; got {self.volume.shape}"
            )
        positive("spacing", self.spacing)
        finite_array("x", self.x)
        finite_array("volume", self.volume)
        if is_concrete(self.volume) and not bool(jnp.all(self.volume > 0)):
            i = int(jnp.argmin(self.volume))
            raise ValueError(f"volume must be > 0 for every particle; particle {i} has volume {float(self.volume[i])!r}")

    @property
    def n(self) -> int:
        return self.x.shape[0]

    @property
    def dim(self) -> int:
        return self.x.shape[1]


def grid_points(lower, upper, spacing) -> np.ndarray:
    """Cell centres of a regular grid tiling the box [lower, upper] with cells of size ``spacing``.

    Returns an (N, d) NumPy array in C order of the cell indices (the last coordinate varies
    fastest).
    """
    lower = np.atleast_1d(np.asarray(lower, dtype=float))
    upper = np.atleast_1d(np.asarray(upper, dtype=float))
    positive("spacing", spacing)
    if lower.shape != upper.shape or lower.ndim != 1 or lower.size not in (1, 2, 3):
        raise ValueError(f"lower and upper must be sequences of 1, 2 or 3 numbers of equal length; got {lower}, {upper}")
    extent = upper - lower
    if np.any(extent <= 0):
        raise ValueError(f"upper must exceed lower in every direction; got lower={lower}, upper={upper}")
    cells = extent / spacing
    counts = np.rint(cells).astype(int)
    if np.any(np.abs(cells - counts) > 1e-6 * np.maximum(cells, 1)) or np.any(counts < 1):
        raise ValueError(f"spacing {spacing} must divide the box extent {extent} into a whole number of cells")
    axes = [lower[k] + spacing * (np.arange(counts[k]) + 0.5) for k in range(lower.size)]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=-1)


def grid(lower, upper, spacing, *, thickness: float | None = None, dtype=None) -> Particles:
    """Particles at the cell centres of a regular grid on the box [lower, upper].

    Each particle's volume is its cell's measure spacing^d; in 2-D a ``thickness`` [m] turns the
    area into a volume (spacing^2 * thickness).
    """
    dtype = float_dtype("dtype", dtype)
    x = grid_points(lower, upper, spacing)
    cell = spacing ** x.shape[1]
    if thickness is not None:
        positive("thickness", thickness)
        if x.shape[1] != 2:
            raise ValueError(f"thickness applies to 2-D grids only; got a {x.shape[1]}-D grid")
        cell *= thickness
    return Particles(jnp.asarray(x, dtype), jnp.full(x.shape[0], cell, dtype), spacing)


def plate_with_hole(
    side: float = 0.05,
    radius: float = 0.005,
    spacing: float = 5e-4,
    *,
    thickness: float = 1e-3,
    clamp_layer: float = 0.0,
    dtype=None,
) -> tuple[Particles, dict[str, np.ndarray]]:
    """The reference plate of DESIGN.md §5: a square of side ``side`` centred at the origin with a
    central circular hole of ``radius`` [m], discretised at the cell centres of a regular grid of
    ``spacing`` (particles whose centre lies inside the hole are removed).

    ``clamp_layer`` > 0 adds a fictitious layer of that thickness below y = -side/2 (whole rows of
    cells) that a scene clamps. Volumes are spacing^2 * thickness.

    Returns the particles and named index sets: ``"plate"`` (particles of the plate itself),
    ``"clamp"`` (the fictitious layer), ``"bottom"`` and ``"top"`` (the first and last rows of the
    plate), ``"left"``/``"right"`` (first and last columns), ``"hole"`` (particles within one
    spacing of the hole's edge).
    """
    dtype = float_dtype("dtype", dtype)
    for name, v in (("side", side), ("radius", radius), ("spacing", spacing), ("thickness", thickness)):
        positive(name, v)
    positive("clamp_layer", clamp_layer, allow_zero=True)
    if not radius < side / 2:
        raise ValueError(f"radius must be < side/2 = {side / 2}; got {radius}")
    rows = int(np.rint(clamp_layer / spacing))
    half = side / 2
    x = grid_points([-half, -half - rows * spacing], [half, half], spacing)
    x = x[np.hypot(x[:, 0], x[:, 1]) >= radius]
    in_plate = x[:, 1] > -half
    sets = {
        "plate": np.flatnonzero(in_plate),
        "clamp": np.flatnonzero(~in_plate),
        "bottom": np.flatnonzero(in_plate & (x[:, 1] < -half + spacing)),
        "top": np.flatnonzero(x[:, 1] > half - spacing),
        "left": np.flatnonzero(in_plate & (x[:, 0] < -half + spacing)),
        "right": np.flatnonzero(in_plate & (x[:, 0] > half - spacing)),
        "hole": np.flatnonzero(np.hypot(x[:, 0], x[:, 1]) < radius + spacing),
    }
    particles = Particles(jnp.asarray(x, dtype), jnp.full(x.shape[0], spacing**2 * thickness, dtype), spacing)
    return particles, sets

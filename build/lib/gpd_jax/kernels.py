"""Influence functions and SPH kernels ω(r, δ) with their radial derivatives.

Every kernel is a radial profile φ(q) on q = r/δ ∈ [0, 1), zero for q >= 1, and is evaluated as

    ω(r, δ) = φ(r/δ)                       (influence function, dim=None)
    ω(r, δ) = C_d φ(r/δ) / δ^d             (normalised, ∫_{|ξ|<δ} ω dV = 1 in d dimensions)

so ω is as smooth in δ as φ is in q. ``derivative`` is ∂ω/∂r. The normalisation constants C_d
are computed by adaptive quadrature of the profile (and checked against the closed forms in
the tests).
"""

from __future__ import annotations

import abc
import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from scipy import integrate

from ._checks import choice

def _xp(q):
    """NumPy for host-side float64 quadrature, jax.numpy otherwise."""
    return jnp if isinstance(q, jax.Array | jax.core.Tracer) else np


_SPHERE = {1: 2.0, 2: 2.0 * math.pi, 3: 4.0 * math.pi}  # surface of the unit sphere in R^d


class Kernel(eqx.Module):
    """A radial kernel; subclasses give the profile φ(q) and its derivative on 0 <= q < 1."""

    #: points in (0, 1) where φ is not smooth (quadrature breakpoints)
    breaks: tuple[float, ...] = eqx.field(static=True, default=())

    @abc.abstractmethod
    def profile(self, q):
        """φ(q) for 0 <= q < 1."""

    @abc.abstractmethod
    def profile_derivative(self, q):
        """dφ/dq for 0 <= q < 1."""

    def normalisation(self, dim: int) -> float:
        """C_d with ∫_{|ξ|<δ} C_d φ(|ξ|/δ)/δ^d dV = 1."""
        if dim not in _SPHERE:
            raise ValueError(f"dim must be 1, 2 or 3; got {dim!r}")
        return 1.0 / (_SPHERE[dim] * self.moment(dim - 1))

    def moment(self, p: int) -> float:
        """∫_0^1 φ(q) q^p dq (adaptive quadrature on the host, cached)."""
        return _moment(self, p)

    def _scale(self, horizon, dim):
        return 1.0 if dim is None else self.normalisation(dim) / horizon**dim

    def __call__(self, r, horizon, dim: int | None = None):
        """ω(r, δ); zero for r >= δ. ``dim`` selects the normalised SPH form."""
        q = r / horizon
        inside = q < 1
        return jnp.where(inside, self.profile(jnp.where(inside, q, 0.0)), 0.0) * self._scale(horizon, dim)

    def derivative(self, r, horizon, dim: int | None = None):
        """∂ω/∂r (r, δ); zero for r >= δ."""
        q = r / horizon
        inside = q < 1
        dphi = self.profile_derivative(jnp.where(inside, q, 0.0))
        return jnp.where(inside, dphi, 0.0) * self._scale(horizon, dim) / horizon


@functools.lru_cache(maxsize=None)
def _moment(kernel: Kernel, p: int) -> float:
    edges = (0.0, *kernel.breaks, 1.0)
    return sum(
        integrate.quad(lambda q: float(kernel.profile(np.float64(q))) * q**p, a, b, epsabs=0, epsrel=1e-13)[0]
        for a, b in zip(edges[:-1], edges[1:])
    )


class Constant(Kernel):
    """φ = 1: the constant influence function of bond-based PD."""

    def profile(self, q):
        return _xp(q).ones_like(q)

    def profile_derivative(self, q):
        return _xp(q).zeros_like(q)


class Conical(Kernel):
    """φ = 1 − q: the conical influence function."""

    def profile(self, q):
        return 1.0 - q

    def profile_derivative(self, q):
        return -_xp(q).ones_like(q)


class Gaussian(Kernel):
    """Truncated Gaussian shifted to vanish at the cut-off, continuous in q and δ:
    φ = (exp(−(q/s)²) − exp(−1/s²)) / (1 − exp(−1/s²)), width s = 1/3 of the horizon."""

    width: float = eqx.field(static=True, default=1.0 / 3.0)

    def profile(self, q):
        floor = math.exp(-1.0 / self.width**2)
        return (_xp(q).exp(-((q / self.width) ** 2)) - floor) / (1.0 - floor)

    def profile_derivative(self, q):
        floor = math.exp(-1.0 / self.width**2)
        return -2.0 * q / self.width**2 * _xp(q).exp(-((q / self.width) ** 2)) / (1.0 - floor)


class CubicSpline(Kernel):
    """Monaghan's M4 cubic spline with support δ = 2h (s = 2q):
    φ = 1 − 1.5 s² + 0.75 s³ (s < 1), 0.25 (2 − s)³ (1 <= s < 2)."""

    breaks: tuple[float, ...] = eqx.field(static=True, default=(0.5,))

    def profile(self, q):
        s = 2.0 * q
        return _xp(q).where(s < 1, 1.0 - 1.5 * s**2 + 0.75 * s**3, 0.25 * (2.0 - s) ** 3)

    def profile_derivative(self, q):
        s = 2.0 * q
        return 2.0 * _xp(q).where(s < 1, -3.0 * s + 2.25 * s**2, -0.75 * (2.0 - s) ** 2)


class WendlandC2(Kernel):
    """Wendland C2 (the 2-D/3-D form, used in every dimension): φ = (1 − q)^4 (1 + 4q)."""

    def profile(self, q):
        return (1.0 - q) ** 4 * (1.0 + 4.0 * q)

    def profile_derivative(self, q):
        return -20.0 * q * (1.0 - q) ** 3


constant = Constant()
conical = Conical()
gaussian = Gaussian()
cubic_spline = CubicSpline()
wendland_c2 = WendlandC2()

KERNELS = {
    "constant": constant,
    "conical": conical,
    "gaussian": gaussian,
    "cubic_spline": cubic_spline,
    "wendland_c2": wendland_c2,
}


def get(kernel: str | Kernel) -> Kernel:
    """A kernel by name (one of ``KERNELS``) or the kernel itself."""
    if isinstance(kernel, Kernel):
        return kernel
    choice("kernel", kernel, tuple(KERNELS))
    return KERNELS[kernel]


def partial_volume(length, horizon, spacing):
    """Fraction of a neighbour's cell inside the horizon, linear across a layer Δx wide:
    1 for r <= δ − Δx/2, (δ + Δx/2 − r)/Δx across the layer, 0 beyond. Continuous in δ, so bonds
    entering or leaving the horizon do not make the solution jump."""
    return jnp.clip((horizon + 0.5 * spacing - length) / spacing, 0.0, 1.0)


def bond_weight(kernel: Kernel, length, horizon, *, spacing=None, dim: int | None = None):
    """Quadrature weight factor of each bond: ω(|ξ|, δ), times the partial volume of the
    neighbour's cell when ``spacing`` is given. With partial volumes the profile is held at its
    cut-off value φ(1) across the layer δ < r < δ + Δx/2 (this matters for the constant kernel,
    whose φ(1) = 1; the others vanish there)."""
    if spacing is None:
        return kernel(length, horizon, dim)
    q = jnp.clip(length / horizon, 0.0, 1.0)
    return kernel.profile(q) * kernel._scale(horizon, dim) * partial_volume(length, horizon, spacing)

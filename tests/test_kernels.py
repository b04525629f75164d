import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gpd_jax import geometry, kernels

# Closed-form normalisations C_d (support radius δ), independent of the quadrature in kernels.py.
CLOSED_FORM = {
    ("constant", 1): 1 / 2,
    ("constant", 2): 1 / math.pi,
    ("constant", 3): 3 / (4 * math.pi),
    ("conical", 1): 1.0,
    ("conical", 2): 3 / math.pi,
    ("conical", 3): 3 / math.pi,
    ("cubic_spline", 1): 4 / 3,  # 2/(3h), h = δ/2
    ("cubic_spline", 2): 40 / (7 * math.pi),  # 10/(7πh²)
    ("cubic_spline", 3): 8 / math.pi,  # 1/(πh³)
    ("wendland_c2", 2): 7 / math.pi,
    ("wendland_c2", 3): 21 / (2 * math.pi),
}


@pytest.mark.parametrize(("name", "dim"), sorted(CLOSED_FORM))
def test_normalisation_matches_closed_form(name, dim):
    assert kernels.get(name).normalisation(dim) == pytest.approx(CLOSED_FORM[(name, dim)], rel=1e-12)


@pytest.mark.parametrize("name", sorted(kernels.KERNELS))
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_normalised_kernel_integrates_to_one_on_a_grid(name, dim):
    delta = 1.0
    spacing = {1: 1e-3, 2: 1e-2, 3: 4e-2}[dim]
    p = geometry.grid([-1.0] * dim, [1.0] * dim, spacing)
    r = jnp.linalg.norm(p.x, axis=1)
    total = float(jnp.sum(kernels.get(name)(r, delta, dim) * p.volume))
    tol = {1: 2e-3, 2: 2e-2, 3: 5e-2}[dim] if name == "constant" else {1: 1e-5, 2: 1e-3, 3: 5e-3}[dim]
    assert total == pytest.approx(1.0, rel=tol)


@pytest.mark.parametrize("name", sorted(kernels.KERNELS))
def test_radial_derivative_matches_autodiff(name):
    k = kernels.get(name)
    r = jnp.linspace(0.01, 0.99, 37) * 0.3
    auto = jax.vmap(jax.grad(lambda s: k(s, 0.3, 2)))(r)
    np.testing.assert_allclose(k.derivative(r, 0.3, 2), auto, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("name", sorted(kernels.KERNELS))
def test_smooth_in_horizon(name):
    # ∂ω/∂δ by autodiff agrees with a central difference and is finite (needed for ∂/∂horizon).
    k = kernels.get(name)
    r = jnp.array([0.05, 0.13, 0.21])
    f = lambda d: jnp.sum(k(r, d, 2))
    h = 1e-6
    fd = (f(0.3 + h) - f(0.3 - h)) / (2 * h)
    assert np.isfinite(float(jax.grad(f)(0.3)))
    assert float(jax.grad(f)(0.3)) == pytest.approx(float(fd), rel=1e-6)


def test_zero_outside_horizon():
    for k in kernels.KERNELS.values():
        assert float(jnp.max(jnp.abs(k(jnp.array([1.0, 1.5]), 1.0)))) == 0.0


def test_partial_volume_is_continuous_in_horizon():
    r = jnp.array(1.0)
    d = jnp.linspace(0.9, 1.1, 2001)
    beta = jax.vmap(lambda h: kernels.partial_volume(r, h, 0.1))(d)
    assert float(beta[0]) == 0.0 and float(beta[-1]) == 1.0
    assert float(jnp.max(jnp.abs(jnp.diff(beta)))) <= 1e-4 / 0.1 + 1e-12


def test_unknown_kernel_name():
    with pytest.raises(ValueError, match="kernel.*'wendland_c2'"):
        kernels.get("quintic")

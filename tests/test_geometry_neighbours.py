import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gpd_jax import geometry, neighbours
from gpd_jax.geometry import Particles


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_grid_counts_volumes_and_centres(dim):
    p = geometry.grid([0.0] * dim, [1.0] * dim, 0.25)
    assert p.n == 4**dim and p.dim == dim
    assert float(jnp.sum(p.volume)) == pytest.approx(1.0)
    assert float(jnp.min(p.x)) == pytest.approx(0.125) and float(jnp.max(p.x)) == pytest.approx(0.875)


def test_grid_thickness_makes_2d_volumes():
    p = geometry.grid([0, 0], [1, 2], 0.5, thickness=0.01)
    assert float(jnp.sum(p.volume)) == pytest.approx(2 * 0.01)


def test_plate_with_hole_area_and_sets():
    a, r, h = 0.05, 0.005, 5e-4
    p, sets = geometry.plate_with_hole(a, r, h, thickness=1e-3, clamp_layer=3 * h)
    x = np.asarray(p.x)
    assert np.all(np.hypot(x[:, 0], x[:, 1]) >= r)
    area = float(jnp.sum(p.volume[sets["plate"]])) / 1e-3
    assert area == pytest.approx(a * a - math.pi * r * r, rel=2 * h / r * 0.05)
    assert len(sets["clamp"]) == 3 * round(a / h)
    assert np.all(x[sets["clamp"], 1] < -a / 2) and np.all(x[sets["top"], 1] > a / 2 - h)
    assert np.all(np.hypot(*x[sets["hole"]].T) < r + h)
    assert set(sets["plate"]) | set(sets["clamp"]) == set(range(p.n))


def _brute_pairs(x, radius):
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    i, j = np.nonzero((d < radius) & (d > 0))
    return set(zip(i.tolist(), j.tolist()))


def test_neighbour_list_is_symmetric_and_complete():
    rng = np.random.default_rng(0)
    p0 = geometry.grid([0, 0], [1, 1], 0.1)
    x = np.asarray(p0.x) + rng.uniform(-0.03, 0.03, p0.x.shape)
    p = Particles(x, p0.volume, 0.1)
    nl = neighbours.build(p, 0.3)
    index, mask = np.asarray(nl.index), np.asarray(nl.mask)
    got = {(i, int(index[i, k])) for i, k in zip(*np.nonzero(mask))}
    assert got == _brute_pairs(x, nl.radius)
    assert all((j, i) in got for i, j in got)
    rev = np.asarray(nl.reverse_index)
    i, k = np.nonzero(mask)
    assert np.all(index[index[i, k], rev[i, k]] == i)
    xi = np.asarray(nl.xi)
    np.testing.assert_allclose(xi[i, k], x[index[i, k]] - x[i], atol=1e-15)
    assert np.all(np.asarray(nl.length) > 0)


def test_capacity_padding_and_too_small():
    p = geometry.grid([0, 0], [1, 1], 0.1)
    nl = neighbours.build(p, 0.3)
    padded = neighbours.build(p, 0.3, capacity=nl.capacity + 5)
    assert padded.capacity == nl.capacity + 5 and padded.n_bonds == nl.n_bonds
    with pytest.raises(ValueError, match="capacity"):
        neighbours.build(p, 0.3, capacity=nl.capacity - 1)


def test_lonely_particle_is_named():
    x = np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0], [5.0, 5.0]])
    p = Particles(x, np.ones(4), 0.1)
    with pytest.raises(ValueError, match=r"1 particle\(s\) have no neighbour.*3 at \[5.0, 5.0\]"):
        neighbours.build(p, 0.2)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"horizon_max": 0.0}, "horizon_max must be finite and > 0"),
        ({"horizon_max": -1.0}, "horizon_max must be finite and > 0"),
        ({"horizon_max": float("nan")}, "horizon_max must be finite"),
        ({"horizon_max": 0.05}, "horizon_max must be >= the particle spacing"),
        ({"horizon_max": 50.0}, "horizon_max must not exceed the body's size"),
    ],
)
def test_bad_horizon(kwargs, match):
    p = geometry.grid([0, 0], [1, 1], 0.1)
    with pytest.raises(ValueError, match=match):
        neighbours.build(p, **kwargs)


def test_duplicate_particles():
    x = np.array([[0.0, 0.0], [0.1, 0.0], [0.1, 0.0]])
    with pytest.raises(ValueError, match="particles must be distinct: particles 1 and 2"):
        neighbours.build(Particles(x, np.ones(3), 0.1), 0.2)


@pytest.mark.parametrize(
    ("x", "volume", "spacing", "match"),
    [
        (np.array([[0.0, np.nan]]), np.ones(1), 0.1, r"x must be finite; entry \(0, 1\)"),
        (np.array([[0.0, np.inf]]), np.ones(1), 0.1, "x must be finite"),
        (np.zeros((2, 2)), np.array([1.0, np.nan]), 0.1, "volume must be finite"),
        (np.zeros((2, 2)), np.array([1.0, 0.0]), 0.1, "volume must be > 0 for every particle; particle 1"),
        (np.zeros((2, 2)), np.array([1.0, -2.0]), 0.1, "volume must be > 0"),
        (np.zeros((2, 2)), np.ones(3), 0.1, r"volume must have shape \(N,\) = \(2,\)"),
        (np.zeros((2, 4)), np.ones(2), 0.1, r"x must have shape \(N, d\) with d in 1, 2, 3"),
        (np.zeros(3), np.ones(3), 0.1, r"x must have shape \(N, d\)"),
        (np.zeros((0, 2)), np.ones(0), 0.1, "empty particle set"),
        (np.zeros((2, 2)), np.ones(2), 0.0, "spacing must be finite and > 0"),
        (np.zeros((2, 2)), np.ones(2), -0.1, "spacing must be finite and > 0"),
    ],
)
def test_bad_particles(x, volume, spacing, match):
    with pytest.raises(ValueError, match=match):
        Particles(x, volume, spacing)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: geometry.grid([0, 0], [1, 1], 0.3), "whole number of cells"),
        (lambda: geometry.grid([0, 0], [1, 1], 0.0), "spacing must be finite and > 0"),
        (lambda: geometry.grid([0, 0], [0, 1], 0.5), "upper must exceed lower"),
        (lambda: geometry.grid([0, 0], [1, 1], 0.5, thickness=-1.0), "thickness must be finite and > 0"),
        (lambda: geometry.grid([0], [1], 0.5, thickness=1.0), "thickness applies to 2-D"),
        (lambda: geometry.plate_with_hole(radius=0.03), r"radius must be < side/2"),
        (lambda: geometry.plate_with_hole(thickness=0.0), "thickness must be finite and > 0"),
        (lambda: geometry.plate_with_hole(spacing=-1.0), "spacing must be finite and > 0"),
    ],
)
def test_bad_geometry(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_fused_sum_is_the_sum_with_its_derivatives_and_batching():
    # the one-pass sum of the bond sums (gpd_jax/_fused_sum.py) against jnp.sum: values, JVP,
    # linearize + transpose (reverse mode), vmap over either axis, and second derivatives
    from gpd_jax._fused_sum import fused_sum

    rng = np.random.default_rng(0)
    a, b, ta, tb = (jnp.asarray(rng.standard_normal((5, 7))) for _ in range(4))

    def f(a, b):  # a nonlinear function of the sums, so every rule is exercised
        s, t = fused_sum((jnp.sin(a) * b, a * a))
        return jnp.sum(s * t ** 2)

    def ref(a, b):
        return jnp.sum(jnp.sum(jnp.sin(a) * b, 1) * jnp.sum(a * a, 1) ** 2)

    np.testing.assert_allclose(f(a, b), ref(a, b), rtol=1e-13)
    np.testing.assert_allclose(jax.jvp(f, (a, b), (ta, tb))[1], jax.jvp(ref, (a, b), (ta, tb))[1], rtol=1e-12)
    for got, want in zip(jax.grad(f, (0, 1))(a, b), jax.grad(ref, (0, 1))(a, b)):
        np.testing.assert_allclose(got, want, rtol=1e-12)
    hvp = lambda g: jax.jvp(jax.grad(g), (a,), (ta,))[1]  # noqa: E731
    np.testing.assert_allclose(hvp(lambda a: f(a, b)), hvp(lambda a: ref(a, b)), rtol=1e-11)
    _, lin = jax.linearize(lambda a: fused_sum((a, 2 * a)), a)
    (ct,) = jax.linear_transpose(lin, a)((jnp.ones(5), jnp.zeros(5)))
    np.testing.assert_array_equal(ct, np.ones((5, 7)))
    c = jnp.asarray(rng.standard_normal((3, 5, 7)))
    for axis in (0, 2):  # a batched and an unbatched operand
        x = jnp.moveaxis(c, axis, 0)
        y = jnp.asarray(rng.standard_normal(x.shape[1:]))
        out = jax.vmap(lambda x, y: fused_sum((x, y * x)), in_axes=(axis, None))(c, y)
        np.testing.assert_allclose(out[0], jnp.sum(x, 2), rtol=1e-13)
        np.testing.assert_allclose(out[1], jnp.sum(y * x, 2), rtol=1e-13)
    assert jax.jit(fused_sum, static_argnums=1)((a, b), 0)[1].shape == (7,)
    with pytest.raises(ValueError, match="one shape"):
        fused_sum((a, b[:, :3]))


@pytest.mark.parametrize("shape", [(4, 1), (4, 6), (4, 7), (4, 7, 2, 3)])
def test_slot_sum_equals_the_sum_over_bond_slots(shape):
    # even, odd and single-slot K (two half-width sums plus the odd slot), and tensor components
    from gpd_jax._fused_sum import slot_sum

    g = jnp.asarray(np.random.default_rng(1).standard_normal(shape))
    np.testing.assert_allclose(jax.jit(slot_sum)(g), jnp.sum(g, 1), rtol=1e-13)
    np.testing.assert_allclose(jax.grad(lambda g: jnp.sum(slot_sum(g) ** 2))(g),
                               jax.grad(lambda g: jnp.sum(jnp.sum(g, 1) ** 2))(g), rtol=1e-13)

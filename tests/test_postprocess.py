"""Stress recovery at a traction-free hole (postprocess.hole_edge_stress) against Kirsch's solution."""

import numpy as np
import pytest

from gpd_jax import fem, postprocess

RADIUS, S = 0.005, 1e8


def kirsch(x, angle=np.pi / 2):
    """Kirsch's stress [Pa] around a hole of radius RADIUS in an infinite plate under a uniaxial
    stress S at infinity along the direction ``angle`` from the x axis: fem.kirsch_stress (load
    along y) turned by angle − π/2."""
    a = angle - np.pi / 2
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return R @ fem.kirsch_stress(x @ R, RADIUS, S) @ R.T


def annulus(n, inner, outer, seed=0):
    rng = np.random.default_rng(seed)
    r, th = RADIUS * (inner + (outer - inner) * rng.random(n)), 2 * np.pi * rng.random(n)
    return np.stack([r * np.cos(th), r * np.sin(th)], -1)


@pytest.mark.parametrize("angle", [np.pi / 2, np.pi / 6])  # along y (Kt = 3), and along 30° (no symmetry)
def test_kirsch_field_is_recovered_exactly_up_to_the_edge(angle):
    x = annulus(300, 1.4, 2.4)
    fitted = postprocess.hole_edge_stress(x, kirsch(x, angle), RADIUS)
    edge = fitted([(RADIUS, 0.0)])
    assert edge[0, 1, 1] / S == pytest.approx(1 - 2 * np.cos(2 * angle), abs=1e-10)  # σθθ(R, 0) = S(1 − 2 cos 2α)
    inside = annulus(50, 1.0, 1.4, seed=1)
    assert np.abs(fitted(inside) - kirsch(inside, angle)).max() / S < 1e-10


def test_fitted_field_has_zero_traction_on_the_hole():
    x = annulus(300, 1.4, 2.4)
    sigma = kirsch(x) + 0.05 * S * np.random.default_rng(2).standard_normal((300, 2, 2))
    sigma = 0.5 * (sigma + np.swapaxes(sigma, 1, 2))  # noisy samples: the constraint still holds exactly
    th = np.linspace(0, 2 * np.pi, 37)
    n = np.stack([np.cos(th), np.sin(th)], -1)
    traction = np.einsum("pab,pb->pa", postprocess.hole_edge_stress(x, sigma, RADIUS)(RADIUS * n), n)
    assert np.abs(traction).max() / S < 1e-10


@pytest.mark.parametrize("x, sigma, name", [(np.zeros((40, 3)), np.zeros((40, 2, 2)), "x must be"),
                                            (np.zeros((40, 2)), np.zeros((40, 3, 3)), "sigma"),
                                            (annulus(10, 1.4, 2.4), np.zeros((10, 2, 2)), "need at least"),
                                            (annulus(40, 0.5, 2.4), np.zeros((40, 2, 2)), "outside the hole")])
def test_bad_samples_are_refused(x, sigma, name):
    with pytest.raises(ValueError, match=name):
        postprocess.hole_edge_stress(x, sigma, RADIUS)


def test_non_positive_radius_is_refused():
    x = annulus(40, 1.4, 2.4)
    with pytest.raises(ValueError, match="radius"):
        postprocess.hole_edge_stress(x, kirsch(x), 0.0)

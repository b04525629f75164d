"""Zero-energy (hourglass) modes of the correspondence model on a periodic grid, where the
checkerboard is an exact eigenmode (the small version of benchmarks/stability/zero_energy.py).

On a complete, symmetric neighbourhood Σ_j ω (u_j − u_i) ⊗ ξ_ij V_j vanishes for any field whose
difference u_j − u_i is even in ξ — the checkerboard (−1)^(p+q) and the stripes (−1)^p — so the
deformation gradient of Eq. 50 is F = I at every particle and the plain correspondence force is
zero: the mode costs no energy. The stabilisation force G_s c ω z/|ξ| with z = 2η − (H_i + H_j)ξ
is then the only force, and it is linear in G_s. The tests check these identities, and that
velocity Verlet follows the closed-form solution of the discrete harmonic oscillator for this
exact eigenmode (bounded by the initial amplitude when the mode has stiffness, constant when it
has none).
"""

import jax.numpy as jnp
import numpy as np
import pytest

import gpd_jax as gpd
from benchmarks.stability.zero_energy import RHO, checkerboard, patterns, periodic_square, trajectory

N, DX = 8, 0.125  # 8 × 8 periodic square, m = 3: the smallest box with every bond counted once
STABILISATION = (0.0, 0.01, 0.1, 1.0)


def _omega2(scene, u):
    """uᵀKu / uᵀMu [1/s²] with K u = −V f(u) (the models are linear in u)."""
    vol = np.asarray(scene.volume)[:, None]
    f = np.asarray(gpd.internal_force(jnp.asarray(u), scene))
    return float(-np.sum(vol * u * f) / np.sum(RHO * vol * u * u)), f


@pytest.fixture(scope="module")
def stiffness():
    """ω² of the four Nyquist patterns for every stabilisation and for the bond-based model."""
    out = {}
    for name in [f"corr:{g:g}" for g in STABILISATION] + ["bond"]:
        scene = periodic_square(name, N, DX)
        out[name] = {k: _omega2(scene, u) for k, u in patterns(scene).items()}
    return out


def test_checkerboard_and_stripes_are_zero_energy_modes_without_stabilisation(stiffness):
    for key in ("x", "y", "stripe_x", "stripe_y"):
        w2_plain, f_plain = stiffness["corr:0"][key]
        w2_bond, _ = stiffness["bond"][key]
        assert w2_bond > 0
        assert abs(w2_plain) <= 1e-10 * w2_bond, key
        # the force itself vanishes (F = I everywhere), not only its work: |f| against the
        # stabilised model's force on the same pattern
        assert np.abs(f_plain).max() <= 1e-10 * np.abs(stiffness["corr:0.1"][key][1]).max(), key


def test_checkerboard_stiffness_is_linear_and_increasing_in_the_stabilisation(stiffness):
    for key in ("x", "y", "stripe_x", "stripe_y"):
        w2 = np.array([stiffness[f"corr:{g:g}"][key][0] for g in STABILISATION])
        assert np.all(np.diff(w2) > 0), key
        per_unit = w2[1:] / np.array(STABILISATION[1:])  # the stabilisation force is the only force: ω² = G_s q
        np.testing.assert_allclose(per_unit, per_unit[-1], rtol=1e-9, err_msg=key)


@pytest.mark.parametrize("gs", [0.0, 0.1])
def test_verlet_follows_the_discrete_oscillator_of_the_checkerboard_mode(gs):
    # for an eigenmode K c = ω² M c velocity Verlet from rest gives u_n = A cos(n θ) c with
    # cos θ = 1 − ω² Δt²/2 (the recurrence u_{n+1} − 2 u_n + u_{n−1} = −ω² Δt² u_n, u_1 = u_0 cos θ):
    # bounded by A when ω² > 0 (dt below the stable step), constant when the mode has no stiffness
    scene = periodic_square(f"corr:{gs:g}", N, DX)
    c = checkerboard(scene)
    amplitude = 1e-4
    u0 = np.stack([amplitude * c, np.zeros_like(c)], 1)
    w2, f = _omega2(scene, u0)
    if gs:  # an eigenmode: the force is parallel to the pattern
        assert np.linalg.norm(f + RHO * w2 * u0) <= 1e-10 * np.linalg.norm(f)
    dt = 0.8 * float(gpd.stable_time_step(scene))
    assert w2 * dt**2 < 4  # the mode itself is resolved by the step
    record, steps = 5, 200
    t, us = trajectory(scene, u0, dt, steps, record)
    amp = us[:, :, 0] @ c / (c @ c)
    theta = np.arccos(1 - 0.5 * w2 * dt**2)
    np.testing.assert_allclose(amp, amplitude * np.cos(theta * record * np.arange(len(t))), rtol=0, atol=1e-9 * amplitude)
    assert np.abs(amp).max() <= amplitude * (1 + 1e-9)
    assert np.abs(us[:, :, 1]).max() <= 1e-12 * amplitude  # the x-checkerboard does not couple to y
    if gs == 0.0:
        np.testing.assert_allclose(amp, amplitude, rtol=1e-12)  # neutral: neither restored nor growing
    else:
        assert theta * steps > np.pi  # the run covers more than half a period: the sign reverses
        assert amp.min() < -0.5 * amplitude

"""Calibration recovers known parameters from synthetic data (the GPD solution itself)."""

import numpy as np
import pytest

import gpd_jax as gpd
from gpd_jax.calibrate import calibrate


@pytest.fixture(scope="module")
def lps_scene():
    # the gather path: this calibration is compile-bound and the stencil path compiles slower (speed-note.md)
    return gpd.scenes.plate_with_hole(dx=1.25e-3, model="lps", nu=0.3, bonds="gather")


def test_lbfgs_recovers_E_and_nu(lps_scene):
    target = gpd.solve(lps_scene, "static", rtol=1e-12).u  # E = 200 GPa, ν = 0.3
    r = calibrate(lps_scene, target, ("E", "nu"), start={"E": 120e9, "nu": 0.2}, steps=40, gtol=1e-8)
    print(f"\nL-BFGS: {r.steps} steps, E = {r.values['E']:.6e}, ν = {r.values['nu']:.8f}, loss {r.loss[0]:.2e} -> {r.loss[-1]:.2e}")
    assert r.values["E"] == pytest.approx(200e9, rel=1e-6)
    assert r.values["nu"] == pytest.approx(0.3, rel=1e-6)
    assert r.steps <= 40 and r.loss[-1] < 1e-10 * r.loss[0]
    assert len(r.grad_norm) == r.steps and np.all(np.isfinite(r.grad_norm))


def test_adam_decreases_the_misfit(lps_scene):
    target = gpd.solve(lps_scene, "static", rtol=1e-12).u
    r = calibrate(lps_scene, target, ("E",), start={"E": 150e9}, optimiser="adam", steps=15, learning_rate=0.05)
    assert r.loss[-1] < 0.2 * r.loss[0]  # 0.111 -> 0.013 measured in 15 steps
    assert abs(r.values["E"] / 200e9 - 1) < abs(150 / 200 - 1)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(params=("G",)), "unknown params 'G'"),
        (dict(optimiser="sgd"), "unknown optimiser 'sgd'"),
        (dict(target=np.zeros((3, 2))), r"target must have shape"),
    ],
)
def test_calibrate_bad_input(lps_scene, kwargs, match):
    target = kwargs.pop("target", np.zeros(lps_scene.prescribed.shape))
    with pytest.raises(ValueError, match=match):
        calibrate(lps_scene, target, **kwargs)

"""``solve(scene, method=...)``: explicit Verlet, adaptive dynamic relaxation, static Krylov."""

from __future__ import annotations

import jax
import numpy as np

from .. import progress as _progress
from .._checks import choice, is_concrete, positive
from ..scene import Scene
from ._common import Solution, report_non_finite, stable_time_step
from .relaxation import solve_relaxation
from .static import solve_static
from .verlet import solve_verlet

METHODS = ("static", "relaxation", "verlet")


def solve(scene: Scene, method: str = "static", *, dt=None, steps: int | None = None, safety: float = 0.8,
          force_dt: bool = False, progress=False, **options) -> Solution:
    """Solve a scene.

    Args:
        scene: the problem.
        method: "static" (matrix-free Krylov, options ``rtol``, ``max_steps``, ``krylov``),
            "relaxation" (adaptive dynamic relaxation, options ``rtol``, ``max_steps``, ``chunk``)
            or "verlet" (explicit dynamics for ``steps`` steps of ``dt`` [s]; default
            dt = ``safety`` × the stable step; options ``u0``, ``v0``, ``rho0``, ``record_energy``).
        force_dt: allow a ``dt`` above the stable time step of :func:`stable_time_step`.
        progress: "relaxation" and "verlet": show a progress bar (:mod:`gpd_jax.progress`):
            False (default), True, or "auto" (on in a terminal or notebook, off in CI).

    Non-finite results raise FloatingPointError naming the step (Verlet) and the particle.
    """
    choice("method", method, METHODS)
    if "krylov" in options:
        choice("krylov", options["krylov"], ("auto", "cg", "bicgstab", "gmres"))
    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be a gpd_jax.Scene; got {type(scene).__name__}")
    if method == "verlet":
        if steps is None or int(steps) < 1:
            raise ValueError(f"steps must be a positive integer for method='verlet'; got {steps!r}")
        positive("safety", safety)
        stable = stable_time_step(scene)
        if dt is None:
            dt = safety * stable
        else:
            positive("dt", dt)
            if not force_dt and is_concrete(dt, stable) and float(dt) > float(stable):
                raise ValueError(
                    f"dt = {float(dt):.4g} s exceeds the stable time step {float(stable):.4g} s (Silling & Askari 2005); "
                    "lower dt or pass force_dt=True"
                )
        show = _progress.wanted(progress)
        with _progress.bar("verlet", total=int(steps), unit="step", enabled=show):
            sol = solve_verlet(scene, dt, int(steps), progress=show, **options)
            if show:
                _progress.update(jax.device_get(sol.iterations))
        if is_concrete(sol.u) and int(sol.history["first_bad_step"]) >= 0:
            i = int(sol.history["bad_particle"])
            raise FloatingPointError(
                f"the Verlet run blew up at step {int(sol.history['first_bad_step'])}: particle {i} at "
                f"x = {np.asarray(scene.particles.x[i]).tolist()} became non-finite (dt = {float(dt):.4g} s, "
                f"stable step {float(stable):.4g} s); the solution holds the last finite state"
            )
    elif method == "relaxation":
        show = _progress.wanted(progress)
        with _progress.bar("relaxation", unit="it", enabled=show):
            sol = solve_relaxation(scene, progress=show, **options)
    else:
        sol = solve_static(scene, **options)
    if is_concrete(sol.u):
        report_non_finite(sol.u, scene, sol.iterations if method == "relaxation" else None)
    return sol


__all__ = ["Solution", "solve", "stable_time_step", "METHODS"]

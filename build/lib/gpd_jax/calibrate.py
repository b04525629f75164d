"""Fitting horizon and material parameters to reference displacements with optax."""

from __future__ import annotations

from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ._checks import choice
from .scene import Scene
from .solvers.static import solve_static

#: where each parameter lives in a Scene
PARAMETERS = {
    "E": lambda s: s.material.E,
    "nu": lambda s: s.material.nu,
    "density": lambda s: s.material.density,
    "horizon": lambda s: s.horizon,
}


@dataclass
class CalibrationResult:
    """Fitted values (SI units), and the loss and gradient-norm history of each step."""

    values: dict
    loss: list
    grad_norm: list
    steps: int


def _bounds(scene: Scene, name: str):
    """(kind, low, high) of each parameter's transform: log for positive ones, a sigmoid onto
    the admissible interval for ν (−1, 1/2) and for the horizon [Δx, horizon_max]."""
    if name == "nu":
        return "sigmoid", -1.0, 0.5
    if name == "horizon":
        return "sigmoid", scene.particles.spacing, scene.bonds.radius - 0.5 * scene.particles.spacing
    return "log", 0.0, np.inf


def _to_unbounded(value, kind, low, high):
    if kind == "log":
        return jnp.log(value)
    p = (value - low) / (high - low)
    return jnp.log(p / (1 - p))


def _to_bounded(z, kind, low, high):
    return jnp.exp(z) if kind == "log" else low + (high - low) * jax.nn.sigmoid(z)


def calibrate(scene: Scene, target, params=("E", "nu"), *, start: dict | None = None, mask=None,
              optimiser: str = "lbfgs", steps: int = 100, learning_rate: float = 0.05, gtol: float = 1e-10,
              rtol: float = 1e-10) -> CalibrationResult:
    """Fit ``params`` (names of :data:`PARAMETERS`) so that the static solution matches
    ``target`` displacements (N, d) [m] on the particles ``mask`` (default: all free ones).

    Loss: Σ |u − target|² / Σ |target|² over the mask. Parameters are optimised in unbounded
    coordinates (log for positive ones, a sigmoid for bounded ones, see ``_bounds``), with
    optax ``"lbfgs"`` (zoom line search) or ``"adam"``, from ``start`` (default: the scene's
    values), for at most ``steps`` steps or until the gradient norm is below ``gtol``. Each
    step costs a static solve and one adjoint solve (implicit function theorem).
    """
    for name in params:
        choice("params", name, tuple(PARAMETERS))
    choice("optimiser", optimiser, ("lbfgs", "adam"))
    target = jnp.asarray(target)
    if target.shape != scene.prescribed.shape:
        raise ValueError(f"target must have shape {scene.prescribed.shape} (N, d); got {target.shape}")
    weight = jnp.asarray(~np.asarray(scene.fixed).any(axis=1) if mask is None else np.isin(np.arange(target.shape[0]), mask))
    bounds = {n: _bounds(scene, n) for n in params}
    start = {n: (start or {}).get(n, PARAMETERS[n](scene)) for n in params}
    z0 = {n: _to_unbounded(jnp.asarray(start[n], float), *bounds[n]) for n in params}
    norm = jnp.sum(jnp.where(weight[:, None], target, 0.0) ** 2)

    @eqx.filter_jit
    def loss(z, scene):
        s = scene
        for n in params:
            s = eqx.tree_at(PARAMETERS[n], s, _to_bounded(z[n], *bounds[n]))
        u = solve_static(s, rtol=rtol).u
        return jnp.sum(jnp.where(weight[:, None], u - target, 0.0) ** 2) / norm

    fun = lambda z: loss(z, scene)
    z = z0
    history, grads = [], []
    if optimiser == "lbfgs":
        opt = optax.lbfgs()
        value_and_grad = eqx.filter_jit(optax.value_and_grad_from_state(fun))
        update = eqx.filter_jit(lambda g, state, z, value: opt.update(g, state, z, value=value, grad=g, value_fn=fun))
    else:
        opt = optax.adam(learning_rate)
        value_and_grad = eqx.filter_jit(jax.value_and_grad(fun))
        update = eqx.filter_jit(opt.update)
    state = opt.init(z)
    for _ in range(steps):
        if optimiser == "lbfgs":
            value, g = value_and_grad(z, state=state)
            updates, state = update(g, state, z, value)
        else:
            value, g = value_and_grad(z)
            updates, state = update(g, state, z)
        gn = float(optax.tree.norm(g)) if hasattr(optax, "tree") else float(optax.global_norm(g))
        history.append(float(value))
        grads.append(gn)
        if gn < gtol:
            break
        z = optax.apply_updates(z, updates)
    values = {n: float(_to_bounded(z[n], *bounds[n])) for n in params}
    return CalibrationResult(values=values, loss=history, grad_norm=grads, steps=len(history))

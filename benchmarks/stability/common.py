"""Shared pieces of the stability studies: jittered plates and their error against FEM."""

from __future__ import annotations

import json
import pathlib

import numpy as np

RESULTS = pathlib.Path(__file__).resolve().parents[1] / "results"


def stiffness_and_mass(scene):
    """The assembled stiffness K = −V ∂f/∂u [N/m] and the lumped masses ρV [kg] on the free
    degrees of freedom (a dense matrix: small scenes only), and their flat indices."""
    import jax
    import jax.numpy as jnp

    from gpd_jax import internal_force

    n, d = scene.fixed.shape
    free = np.flatnonzero(~np.asarray(scene.fixed).ravel())
    vol = np.repeat(np.asarray(scene.volume), d)
    jac = jax.jacfwd(lambda u: internal_force(u.reshape(n, d), scene).ravel())(jnp.zeros(n * d))
    K = -(np.asarray(jac) * vol[:, None])[np.ix_(free, free)]
    return K, float(scene.material.density) * vol[free], free


def jittered_plate(dx: float, m: float, fraction: float, *, seed: int = 0, dtype=None, model: str = "bond",
                   calibration: str = "auto"):
    """The reference plate (rigid clamp) with every particle moved by a uniform random offset of
    up to ``fraction`` × Δx in each coordinate, volumes kept (Δx² t). Plate particles stay in the
    square and outside the hole (an offset that would leave them is dropped), so that the FEM
    reference is defined at every particle. ``fraction = 0`` is the regular plate (grid-stencil
    bonds; a jittered cloud takes the padded gather); ``model`` is
    a name of :data:`gpd_jax.materials.MODELS` (ν = 1/3), ``calibration`` its angular bond factor
    ("auto": the lattice's on the grid, the cloud's once jittered)."""
    from gpd_jax import geometry, scenes, stencil
    from gpd_jax.scene import Dirichlet, Scene, Traction

    options = {} if model == "correspondence" else {"calibration": calibration}
    base = scenes.plate_with_hole(dx, m, model, clamp="rigid", **options)
    P = scenes.PLATE
    x = np.asarray(base.particles.x, dtype=np.float64).copy()
    rng = np.random.default_rng(seed)
    moved = x + rng.uniform(-fraction * dx, fraction * dx, x.shape)
    half = P["side"] / 2
    plate = np.zeros(len(x), bool)
    plate[np.asarray(base.sets["plate"])] = True
    inside = (np.abs(moved[:, 0]) <= half) & (moved[:, 1] <= half) & (np.hypot(moved[:, 0], moved[:, 1]) >= P["radius"])
    inside |= ~plate & (moved[:, 1] < -half)  # clamp particles stay below the plate
    x = np.where(inside[:, None], moved, x)
    dtype = dtype or base.particles.x.dtype
    particles = geometry.Particles(x.astype(dtype), np.asarray(base.particles.volume).astype(dtype), dx)
    sets = {k: np.asarray(v) for k, v in base.sets.items()}
    load = P["load"] / (P["side"] * P["thickness"])
    return Scene(particles, stencil.build_bonds(particles, m * dx), base.material, m * dx,
                 dirichlet=[Dirichlet(sets["clamp"])],
                 loads=[Traction(sets["top"], np.array([0.0, load]), P["side"] * P["thickness"])], sets=sets)


def plate_error(scene, sol, ref) -> float:
    """Relative L2 error of u against the FEM reference at the plate's particles."""
    plate = np.asarray(scene.sets["plate"])
    x = np.asarray(scene.particles.x, dtype=np.float64)[plate]
    u = np.asarray(sol.u, dtype=np.float64)[plate]
    u_fem = ref.displacement_at(x)
    return float(np.linalg.norm(u - u_fem) / np.linalg.norm(u_fem))


def top_displacement_error(scene, sol, ref) -> float:
    """Mean uy of the loaded top layer against the FEM reference's there, minus 1 (> 0: softer)."""
    top = np.asarray(scene.sets["top"])
    x = np.asarray(scene.particles.x, dtype=np.float64)[top]
    return float(np.asarray(sol.u, dtype=np.float64)[top, 1].mean() / ref.displacement_at(x)[:, 1].mean() - 1)


def fem_reference():
    from gpd_jax import fem, scenes

    P = scenes.PLATE
    return fem.plate_with_hole_fem(side=P["side"], radius=P["radius"], thickness=P["thickness"], E=P["E"], nu=1 / 3)


def write(name: str, payload) -> pathlib.Path:
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps(payload, indent=2, default=float))
    return path


def table(rows: list[dict], columns: list[str]) -> str:
    """A plain text table (markdown pipes) of ``rows``."""
    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(fmt(r.get(c, "")) for c in columns) + " |" for r in rows]
    return "\n".join(lines)

"""Checks on forced CPU devices, shared by the sharding tests.

The device count of a JAX process is fixed when JAX starts, so multi-device checks run as a
script in a subprocess started with four forced CPU devices (:func:`run`); the script prints
one JSON line. :data:`SOLVES` defines the solves every such script compares against the
unsharded scene; the script sets ``RELAX_STEPS``, ``RELAX_CHUNK`` and ``VERLET_STEPS`` first.
"""

import json
import os
import subprocess
import sys

#: the solves a script runs on each layout: the static solve and d(Σu)/dE through it (implicit
#: function theorem), a relaxation of a fixed number of steps (rtol out of reach, so every run
#: takes the same steps), and Verlet (u and the damage)
SOLVES = r"""
import warnings
import equinox as eqx
import jax
import jax.numpy as jnp
import gpd_jax as gpd

def static(scene):
    def total(E):
        u = gpd.solve(eqx.tree_at(lambda s: s.material.E, scene, E), "static", rtol=1e-12).u
        return jnp.sum(u), u
    (_, u), g = jax.value_and_grad(total, has_aux=True)(scene.material.E)
    return u, float(g)

def relax(scene):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        sol = gpd.solve(scene, "relaxation", rtol=1e-15, max_steps=RELAX_STEPS, chunk=RELAX_CHUNK)
    return sol.u, int(sol.iterations)

def verlet(scene):
    sol = gpd.solve(scene, "verlet", steps=VERLET_STEPS, progress=False)
    return sol.u, sol.damage
"""


def run(script: str) -> dict:
    """The JSON line that ``script`` prints, run with four forced CPU devices in float64."""
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4", "JAX_ENABLE_X64": "1",
           "JAX_PLATFORMS": "cpu", "GPD_JAX_COMPILATION_CACHE": "0"}
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=1200)
    assert done.returncode == 0, done.stderr[-4000:]
    return json.loads(done.stdout.strip().splitlines()[-1])

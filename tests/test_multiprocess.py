"""Several JAX processes and several devices against the answer of one process on one device.

Two processes on this machine, joined by :func:`gpd_jax.distributed.initialize` with the
coordinator on 127.0.0.1, each started with two forced CPU devices: the mesh over
:func:`jax.devices` holds four devices of which each process drives two, so the slabs' halos
cross both the device and the process boundary. Both run the same script (:data:`WORKER`):
the plate's static solve sharded over the four devices (:func:`gpd_jax.distributed.shard`).

A third process with four forced CPU devices (:data:`FORCED`) runs ``gpd-jax plate-hole
--devices 1`` and ``--devices 2`` and a parameter sweep sharded over its four devices
(``batched_misfit(..., mesh=...)``) beside the unsharded sweep.

The three processes start together; meanwhile this process solves the same plate unsharded
(:func:`gpd_jax.study.run_plate`), the reference of both. Each process prints one JSON line.
"""

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest

from gpd_jax import study

#: the plate with a hole at Δx = 2.5 mm (448 particles, 20 planes along x: four slabs of 5
#: for a reach of 3)
DX = 2.5e-3
#: the static solves' relative residual in the two processes and the reference: tight enough
#: that two solves whose sums run in different orders agree to 1e-12
RTOL = 1e-13

WORKER = r"""
import json
import sys

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_cpu_collectives_implementation", "gloo")  # CPU collectives across processes
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh

import gpd_jax as gpd

rank, port, dx, rtol = int(sys.argv[1]), sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
gpd.distributed.initialize(f"127.0.0.1:{port}", num_processes=2, process_id=rank)
scene = gpd.scenes.plate_with_hole(dx=dx, bonds="stencil")
mesh = Mesh(np.array(jax.devices()), ("x",))  # the four devices of both processes
sol = gpd.solve(gpd.distributed.shard(scene, mesh), "static", rtol=rtol)
out = {"rank": jax.process_index(), "processes": jax.process_count(), "devices": jax.device_count(),
       "local_devices": jax.local_device_count(), "converged": bool(sol.converged),
       "u": multihost_utils.process_allgather(sol.u, tiled=True).tolist()}
print(json.dumps(out))
"""

FORCED = r"""
import json
import pathlib
import sys
import tempfile

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

import gpd_jax as gpd
from gpd_jax import cli
from gpd_jax.calibrate import batched_misfit

dx = sys.argv[1]
out = {"devices": jax.device_count(), "plate_hole": {}}
with tempfile.TemporaryDirectory() as tmp:
    for n in ("1", "2"):
        folder = pathlib.Path(tmp) / n
        status = cli.main(["plate-hole", "--dx", dx, "--devices", n, "--quiet", "--out", str(folder)])
        out["plate_hole"][n] = {"status": status, **json.loads((folder / "result.json").read_text())}
# five horizons over four devices (padded to eight values), against the unsharded sweep; the
# target is any fixed field (a uniform stretch)
scene = gpd.scenes.plate_with_hole(dx=float(dx), bonds="gather", clamp="rigid")
target = 1e-4 * scene.particles.x
horizons = jnp.linspace(2.0, 3.0, 5) * scene.particles.spacing
out["sweep"] = np.asarray(batched_misfit(scene, target, {"horizon": horizons})).tolist()
sharded = batched_misfit(scene, target, {"horizon": horizons}, mesh=Mesh(np.array(jax.devices()), ("batch",)))
out["sweep_sharded"] = np.asarray(sharded).tolist()
print(json.dumps(out))
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(devices: int) -> dict:
    """The subprocesses' environment: ``devices`` forced CPU devices, and XLA's backend
    optimisation level 0 (no LLVM optimisation passes; compilation dominates their time)."""
    flags = f"--xla_force_host_platform_device_count={devices} --xla_backend_optimization_level=0"
    return {**os.environ, "XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu", "GPD_JAX_COMPILATION_CACHE": "0"}


@pytest.fixture(scope="module")
def runs():
    """{"workers": the two processes' outputs, "forced": the four-device process's output,
    "reference": the unsharded run_plate of this process}."""
    port = str(_free_port())
    run = dict(stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    procs = [subprocess.Popen([sys.executable, "-c", WORKER, str(rank), port, str(DX), str(RTOL)], env=_env(2), **run)
             for rank in (0, 1)]
    procs.append(subprocess.Popen([sys.executable, "-c", FORCED, str(DX)], env=_env(4), **run))
    try:
        reference = study.run_plate(dx=DX, solver_options={"rtol": RTOL}, split_compile=False)
        done = [p.communicate(timeout=600) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    for p, (_, err) in zip(procs, done):
        assert p.returncode == 0, err[-4000:]
    outputs = [json.loads(out.strip().splitlines()[-1]) for out, _ in done]
    return {"workers": outputs[:2], "forced": outputs[2], "reference": reference}


@pytest.mark.slow
def test_two_processes_form_one_runtime_of_four_devices(runs):
    assert [o["rank"] for o in runs["workers"]] == [0, 1]
    for o in runs["workers"]:
        assert (o["processes"], o["devices"], o["local_devices"]) == (2, 4, 2)


@pytest.mark.slow
def test_the_solve_over_two_processes_equals_the_single_process_solve(runs):
    ref = np.asarray(runs["reference"].solution.u)
    for o in runs["workers"]:
        u = np.asarray(o["u"])
        assert o["converged"] and u.shape == ref.shape
        assert np.abs(u - ref).max() <= 1e-12 * np.abs(ref).max()


@pytest.mark.slow
@pytest.mark.parametrize("devices", ["1", "2"])
def test_plate_hole_on_devices_gives_the_single_device_result(runs, devices):
    # the command's default rtol 1e-10 (against the reference's 1e-13): displacements agree to
    # that tolerance times the plate's conditioning, on the scale of the largest displacement
    q, ref = runs["forced"]["plate_hole"][devices], runs["reference"].quantities
    assert runs["forced"]["devices"] == 4 and q["status"] == 0 and q["converged"]
    assert (q["particles"], q["bonds"]) == (ref["particles"], ref["bonds"])
    scale = abs(ref["mean_uy_top"])
    for key, value in ref.items():
        if key[:2] in ("ux", "uy") or key == "mean_uy_top":
            assert abs(q[key] - value) <= 1e-8 * scale, (key, q[key], value)
    for key in ("kt", "error_l2", "kt_probe"):
        assert q[key] == pytest.approx(ref[key], rel=1e-8), key


@pytest.mark.slow
def test_a_sweep_sharded_over_four_devices_equals_the_unsharded_sweep(runs):
    f = runs["forced"]
    np.testing.assert_allclose(f["sweep_sharded"], f["sweep"], rtol=1e-12, atol=1e-14)
    assert len(set(f["sweep"])) == 5  # five different misfits

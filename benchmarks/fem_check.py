"""Mesh-converged scikit-fem reference of the clamped plate with a hole.

    python benchmarks/fem_check.py [--cache-dir DIR]

For nu = 1/3 and nu = 0.3 solves ``plate_with_hole_fem(verbose=True)`` cold
(in a fresh temporary cache directory unless ``--cache-dir`` is given), prints
the convergence table, the quantities, Kt and the wall time, then times the
cached reload.  Also reports the Kirsch validation (exact Kirsch tractions on
a finite plate) at three mesh resolutions.  Writes
benchmarks/results/fem_check.json.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import tempfile
import time

import numpy as np

from gpd_jax.fem import (kirsch_displacement, kirsch_plate_fem,
                         plate_with_hole_fem)

NUS = {"1/3": 1 / 3, "0.3": 0.3}


def check_reference(nu: float, cache_dir: pathlib.Path) -> dict:
    start = time.perf_counter()
    sol = plate_with_hole_fem(nu=nu, cache_dir=cache_dir, verbose=True)
    cold = time.perf_counter() - start
    start = time.perf_counter()
    cached = plate_with_hole_fem(nu=nu, cache_dir=cache_dir)
    reload = time.perf_counter() - start
    assert cached.from_cache and np.array_equal(cached.u, sol.u)
    quantities = sol.quantities()
    print("\nquantities (SI):")
    for key, value in quantities.items():
        print(f"  {key:<15} {value: .8e}")
    print(f"Kt = {sol.kt:.5f}; wall time {cold:.2f} s "
          f"({'cache hit' if sol.from_cache else 'cold'}), "
          f"cached reload {reload:.3f} s")
    return {"nu": nu, "kt": sol.kt, "quantities": quantities,
            "converged": sol.converged, "convergence": sol.convergence,
            "from_cache": sol.from_cache, "wall_s": cold,
            "cached_reload_s": reload, "cache_file": str(sol.cache_file)}


def check_kirsch(n: int, nu: float = 0.3, half_width: float = 0.025,
                 radius: float = 0.005, E: float = 200e9,
                 sigma0: float = 1e8) -> dict:
    start = time.perf_counter()
    sol = kirsch_plate_fem(half_width, radius, E, nu, sigma0, n=n)
    wall = time.perf_counter() - start
    nodes = sol.mesh.p.T
    exact = kirsch_displacement(nodes, radius, sigma0, E, nu)
    err = float(np.linalg.norm(sol.displacement_at(nodes) - exact)
                / np.linalg.norm(exact))
    row = {"n": n, "dofs": int(sol.basis.N), "kt": sol.kt,
           "kt_rel_error": abs(sol.kt - 3) / 3, "u_rel_l2_error": err,
           "wall_s": wall}
    print(f"{n:>4} {row['dofs']:>8} {sol.kt:>9.5f} {row['kt_rel_error']:>10.2e} "
          f"{err:>12.2e} {wall:>8.2f}")
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache-dir", type=pathlib.Path, default=None,
                        help="FEM cache directory (default: a fresh "
                             "temporary one, so that the first solve is cold)")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        cache_dir = args.cache_dir or pathlib.Path(tmp)
        reference = {}
        for label, nu in NUS.items():
            print(f"\n=== reference plate, nu = {label} ===")
            reference[label] = check_reference(nu, cache_dir)

    print("\n=== Kirsch validation (plane stress, nu = 0.3, exact tractions) ===")
    print(f"{'n':>4} {'dofs':>8} {'kt':>9} {'kt error':>10} "
          f"{'u rel. L2':>12} {'time[s]':>8}")
    kirsch = [check_kirsch(n) for n in (8, 16, 32)]

    out = pathlib.Path(__file__).parent / "results" / "fem_check.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({
        "platform": platform.platform(), "python": platform.python_version(),
        "cpu_count": os.cpu_count(), "reference": reference,
        "kirsch": kirsch}, indent=2))
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()

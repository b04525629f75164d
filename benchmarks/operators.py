"""Time per call of D (Eq. 22) and F (Eq. 50) on 2-D grids at δ = 3Δx (padded-gather path).

    python benchmarks/operators.py [--sizes 1e4 1e5 1e6] [--float32]

Prints a table and writes benchmarks/results/operators.json.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np
from _timing import timed




def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=float, nargs="+", default=[1e4, 1e5, 1e6])
    ap.add_argument("--float32", action="store_true")
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", not args.float32)
    from gpd_jax import geometry, neighbours
    from gpd_jax import operators as op

    rows = []
    for n in args.sizes:
        side = int(round(np.sqrt(n)))
        h = 1.0 / side
        t0 = time.perf_counter()
        p = geometry.grid([0, 0], [1, 1], h)
        nl = neighbours.build(p, 3 * h)
        setup = time.perf_counter() - t0
        omega = -op.kernel_gradient("cubic_spline", nl, 3 * h, dim=2)
        w = op.influence("constant", nl, 3 * h, spacing=h)
        rng = np.random.default_rng(0)
        u = jnp.asarray(rng.normal(size=(p.n, 2)), p.x.dtype)
        G = jnp.asarray(rng.normal(size=nl.xi.shape), p.x.dtype)
        D = jax.jit(lambda G, om, nl, v: op.nonlocal_divergence(G, om, nl, v))
        F = jax.jit(lambda u, w, nl, v: op.deformation_gradient(u, w, nl, v))
        cd, td = timed(D, G, omega, nl, p.volume)
        cf, tf = timed(F, u, w, nl, p.volume)
        bonds = nl.n_bonds
        rows.append(
            dict(particles=p.n, bonds=bonds, capacity=nl.capacity, setup_s=setup, D_compile_s=cd, D_s=td,
                 D_bonds_per_s=bonds / td, F_compile_s=cf, F_s=tf, F_bonds_per_s=bonds / tf)
        )
        r = rows[-1]
        print(f"N={r['particles']:>8d} bonds={bonds:>9d}  D {td * 1e3:8.2f} ms ({bonds / td / 1e6:7.1f} M bonds/s, "
              f"compile {cd:.2f} s)  F {tf * 1e3:8.2f} ms ({bonds / tf / 1e6:7.1f} M bonds/s, compile {cf:.2f} s)  setup {setup:.2f} s")
    out = pathlib.Path(__file__).parent / "results" / "operators.json"
    out.parent.mkdir(exist_ok=True)
    meta = dict(dtype="float32" if args.float32 else "float64", backend=jax.default_backend(),
                devices=[str(d) for d in jax.devices()], machine=platform.machine(), jax=jax.__version__)
    out.write_text(json.dumps(dict(meta=meta, rows=rows), indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

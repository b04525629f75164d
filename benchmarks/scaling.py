"""Scaling with the number of particles: time per iteration (one internal-force tangent, the
static solver's matvec) against N, with the fitted exponent, and static-solve iterations
against N on the plate with a hole; plus a profile of the default static solve.

    python benchmarks/scaling.py                  # matvec N = 1e3 … 1e6, plate Δx = 1, 0.5, 0.25, 0.125 mm
    python benchmarks/scaling.py --quick          # matvec N ≤ 1e5, plate Δx = 1, 0.5 mm
    python benchmarks/scaling.py --float32

Matvec: square grids, bond-based, δ = 3Δx, the stencil path (and the gather path up to
``--gather-max``), jitted ``jax.linearize`` tangent of f_int, median of repeated calls.
Exponent: least-squares slope of log t against log N over N >= 1e4 (below that, fixed
overheads dominate). Plate: ``gpd_jax.solve(scene)`` defaults (bond-based, m = 3, mirror
clamp, BiCGStab, rtol 1e-8) with each preconditioner, timed after compilation. Profile: the default plate's solve, with
the default (Jacobi) and the multigrid preconditioner, split into setup of the constant bond
data, one application of the solve's own operator (``solvers._common.linear_force``: the force
itself where the bond-based sum unrolls; timed inside a compiled loop) × the number applied (2
per BiCGStab iteration), one V-cycle × as many (multigrid), the residuals, and the rest (Krylov
vector operations, loop overhead).
Writes benchmarks/results/scaling.json and scaling.png.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np
from _timing import timed

RESULTS = pathlib.Path(__file__).parent / "results"
PRECONDITIONERS = ("jacobi", "multigrid")




def matvec_time(scene, repeat):
    import equinox as eqx
    import jax

    import gpd_jax as gpd

    data = eqx.filter_jit(scene.material.bond_data)(scene)
    u = 1e-3 * jax.random.normal(jax.random.PRNGKey(0), scene.particles.x.shape, scene.particles.x.dtype)

    @eqx.filter_jit
    def tangent(scene, data, w):
        return jax.jvp(lambda v: gpd.internal_force(v, scene, data), (u,), (w,))[1]

    return timed(tangent, scene, data, u, repeat=repeat)


def per_application(scene, make_map, repeat):
    """In-loop time of one application of the linear map ``make_map(scene)`` to (N, d) arrays:
    the difference between 10 and 50 applications in one compiled loop, / 40 (no call
    overhead, no set-up)."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    @eqx.filter_jit
    def loop(scene, n):
        apply = make_map(scene)
        return jax.lax.fori_loop(0, n, lambda _, z: 1e-3 * apply(z), jnp.ones_like(scene.particles.x))

    t10, t50 = (timed(loop, scene, n, repeat=repeat)[1] for n in (10, 50))
    return (t50 - t10) / 40


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--sizes", type=float, nargs="+", default=None)
    ap.add_argument("--plate-dx", type=float, nargs="+", default=None)
    ap.add_argument("--gather-max", type=float, default=1e5)
    ap.add_argument("--float32", action="store_true")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--out", default=str(RESULTS / "scaling.json"))
    args = ap.parse_args()
    import jax

    jax.config.update("jax_enable_x64", not args.float32)
    import equinox as eqx

    import gpd_jax as gpd
    from gpd_jax.solvers._common import lifted, linear_force, residual_force, stiffness_diagonal
    from gpd_jax.solvers.static import multigrid_preconditioner, scaled_operator

    sizes = args.sizes or ([1e3, 3e3, 1e4, 3e4, 1e5] if args.quick else [1e3, 3e3, 1e4, 3e4, 1e5, 3e5, 1e6])
    plate_dx = args.plate_dx or ([1e-3, 5e-4] if args.quick else [1e-3, 5e-4, 2.5e-4, 1.25e-4])
    dtype = np.float32 if args.float32 else np.float64

    print(f"{'N':>9} {'path':>8} {'bonds':>10} {'matvec ms':>10} {'ns/bond':>8}")
    mv = []
    for n in sizes:
        side = round(np.sqrt(n))
        p = gpd.geometry.grid([0.0, 0.0], [float(side), float(side)], 1.0, thickness=1.0, dtype=dtype)
        for path in ("stencil", "gather"):
            if path == "gather" and n > args.gather_max:
                continue
            scene = gpd.Scene(p, gpd.build_bonds(p, 3.0, path=path), gpd.BondBased(E=1e9), 3.0)
            _, t = matvec_time(scene, args.repeat)
            row = {"n": int(p.n), "path": path, "bonds": int(scene.bonds.n_bonds), "matvec_s": t}
            mv.append(row)
            print(f"{row['n']:>9} {path:>8} {row['bonds']:>10} {1e3 * t:>10.3f} {1e9 * t / row['bonds']:>8.2f}", flush=True)
    fits = {}
    for path in ("stencil", "gather"):
        sel = [r for r in mv if r["path"] == path and r["n"] >= 1e4]
        if len(sel) >= 2:
            fits[path] = float(np.polyfit(np.log([r["n"] for r in sel]), np.log([r["matvec_s"] for r in sel]), 1)[0])
            print(f"time per matvec ∝ N^{fits[path]:.3f} ({path}, N >= 1e4)")

    print(f"\n{'dx mm':>6} {'N':>7} {'precond':>9} {'iters':>6} {'solve s':>8} {'compile s':>9} {'s/iter':>8} {'residual':>9}")
    plate = []
    for dx in plate_dx:
        scene = gpd.scenes.plate_with_hole(dx, 3.0)
        for pc in PRECONDITIONERS:
            solve = lambda s, pc=pc: gpd.solve(s, preconditioner=pc)  # noqa: E731
            first, t = timed(solve, scene, repeat=3 if dx >= 5e-4 else 1)
            sol = solve(scene)
            row = {"dx": dx, "n": int(scene.particles.n), "preconditioner": pc, "iterations": int(sol.iterations), "solve_s": t,
                   "compile_s": first - t, "residual": float(sol.residual), "bond_path": type(scene.bonds).__name__}
            plate.append(row)
            print(f"{dx * 1e3:>6.3f} {row['n']:>7} {pc:>9} {row['iterations']:>6} {t:>8.3f} {first - t:>9.2f} "
                  f"{t / row['iterations']:>8.5f} {row['residual']:>9.1e}", flush=True)
    for pc in PRECONDITIONERS:
        sel = [r for r in plate if r["preconditioner"] == pc]
        if len(sel) >= 2:
            fits[f"iterations_{pc}"] = float(np.polyfit(np.log([r["n"] for r in sel]), np.log([r["iterations"] for r in sel]), 1)[0])
            print(f"static iterations ∝ N^{fits[f'iterations_{pc}']:.3f} ({pc})")

    # profile of the default plate's static solve
    scene = gpd.scenes.plate_with_hole()
    t_data = timed(eqx.filter_jit(lambda s: (s.material.bond_data(s), stiffness_diagonal(s, s.material.bond_data(s)))),
                   scene, repeat=args.repeat)[1]

    def operator(s):  # the Jacobi-scaled operator each Krylov iteration applies
        data = s.material.bond_data(s)
        f_lin = linear_force(s, data, lifted(s))
        return scaled_operator(s, data, lambda w: -s.volume[:, None] * f_lin(w))

    t_op = per_application(scene, lambda s: operator(s)[0], args.repeat)
    t_vc = per_application(scene, lambda s: multigrid_preconditioner(s, operator(s)[1]), args.repeat)
    data = eqx.filter_jit(scene.material.bond_data)(scene)
    t_res = timed(eqx.filter_jit(lambda s, d: residual_force(s.prescribed, s, d)), scene, data, repeat=args.repeat)[1]
    prof = {}
    for pc in PRECONDITIONERS:
        # the plate study above has timed this solve when its Δx list holds the default plate's
        row = next((r for r in plate if r["n"] == scene.particles.n and r["preconditioner"] == pc), None)
        if row is None:
            solve = lambda s, pc=pc: gpd.solve(s, preconditioner=pc)  # noqa: E731
            first, t = timed(solve, scene, repeat=3)
            row = {"solve_s": t, "compile_s": first - t, "iterations": int(solve(scene).iterations)}
        t_solve, iters = row["solve_s"], row["iterations"]
        n_mv = 2 * iters  # BiCGStab: two operator applications (and preconditioner ones) per iteration
        p = {"solve_s": t_solve, "compile_s": row["compile_s"], "iterations": iters, "operator_s": t_op, "operators": n_mv,
             "operator_total_s": n_mv * t_op, "vcycle_s": t_vc if pc == "multigrid" else 0.0,
             "vcycle_total_s": n_mv * t_vc if pc == "multigrid" else 0.0, "bond_data_s": t_data, "residual_evals_s": 2 * t_res}
        p["rest_s"] = t_solve - p["operator_total_s"] - p["vcycle_total_s"] - t_data - 2 * t_res
        prof[pc] = p
        print(f"\nprofile of the default plate static solve ({scene.particles.n} particles, {type(scene.bonds).__name__}, "
              f"preconditioner {pc!r}):")
        print(f"  total {t_solve:.3f} s after compilation (compile {p['compile_s']:.2f} s), {iters} BiCGStab iterations")
        rows = [("operator_total_s", f"operator (scaled linear_force) {n_mv} × {1e3 * t_op:.3f} ms")]
        if pc == "multigrid":
            rows.append(("vcycle_total_s", f"V-cycle {n_mv} × {1e3 * t_vc:.3f} ms"))
        rows += [("bond_data_s", "constant bond data + Jacobi diagonal (once)"),
                 ("residual_evals_s", "residual at u_D and at the solution"),
                 ("rest_s", "Krylov vector operations, scaling, loop overhead")]
        for k, label in rows:
            print(f"  {label:<52} {p[k]:8.3f} s  {100 * p[k] / t_solve:5.1f} %")
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"matvec": mv, "plate": plate, "fits": fits, "profile": prof, "dtype": np.dtype(dtype).name,
                                   "note": "timings on a 2-core machine shared with other jobs unless stated"}, indent=1))
    print(f"wrote {out}")
    plot(mv, plate, fits, out.with_suffix(".png"))


def plot(mv, plate, fits, path):
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.8))
    for p in ("stencil", "gather"):
        sel = [r for r in mv if r["path"] == p]
        if sel:
            a.loglog([r["n"] for r in sel], [r["matvec_s"] for r in sel], "o-", label=f"{p} (slope {fits.get(p, float('nan')):.2f})")
    a.set_xlabel("particles N")
    a.set_ylabel("time per matvec [s]")
    a.legend()
    for pc in PRECONDITIONERS:
        sel = [r for r in plate if r["preconditioner"] == pc]
        if sel:
            b.loglog([r["n"] for r in sel], [r["iterations"] for r in sel], "s-",
                     label=f"{pc} (slope {fits.get(f'iterations_{pc}', float('nan')):.2f})")
    if plate:
        b.set_xlabel("plate particles N")
        b.set_ylabel("BiCGStab iterations (rtol 1e-8)")
        b.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

"""Run time against error on the plate with a hole: gpd-jax (static and relaxation, float32 and
float64, several Δx and m) beside scikit-fem P1 and P2 at several mesh sizes.

    python benchmarks/time_vs_error.py            # Δx ∈ {1, 0.5, 0.25, 0.125} mm × m ∈ {2, 3, 4}
                                                  # × {static, static-multigrid, relaxation}
                                                  # × {float32, float64}
    python benchmarks/time_vs_error.py --quick    # Δx ∈ {1, 0.5} mm, m = 3
    python benchmarks/time_vs_error.py --dx 5e-4 --m 3 --methods static --dtypes float64

"static" is the static solve with its default ("auto") preconditioner, Jacobi below 20 000
particles; "static-multigrid" the same solve with the grid multigrid V-cycle.

Every gpd-jax case runs in its own process (clean compile cache, its own peak memory, float32 or
float64 for the whole process) through :func:`gpd_jax.study.run_plate`: wall time of the solve
after compilation (static: the fastest of ``REPEAT`` calls), compile time (first call minus second), peak resident memory of the process,
Krylov iterations / relaxation steps, and the relative L2 error of u against the converged P2
reference at the plate's particles. The FEM points use the same error measure at the particles
of the Δx = 0.5 mm plate, against the same reference; their time is mesh + assembly + sparse
direct solve (the fastest of ``REPEAT`` runs). Static solves run to rtol 1e-8 (float64) or 1e-5 (float32, near its floor);
relaxation to 1e-6 (float64) or 1e-5 (float32); float32 static solves use GMRES (BiCGStab breaks
down in float32 on this non-symmetric, mirror-clamped system). ``--max-seconds`` skips relaxation cases whose
estimated time is larger. Writes benchmarks/results/time_vs_error.json and time_vs_error.png
(time against error, Pareto front marked).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import resource
import subprocess
import sys
import time

import numpy as np

RESULTS = pathlib.Path(__file__).parent / "results"
RTOL = {("static", "float64"): 1e-8, ("static", "float32"): 1e-5, ("relaxation", "float64"): 1e-6, ("relaxation", "float32"): 1e-5}
METHODS = ("static", "static-multigrid", "relaxation")
#: static solves and FEM points are timed this many times, the fastest kept
REPEAT = 5


def worker(dx, m, label, dtype):
    import jax

    jax.config.update("jax_enable_x64", dtype == "float64")
    from gpd_jax import solve, study

    method = label.split("-")[0]
    rtol = RTOL[(method, dtype)]
    opts = {"rtol": rtol}
    if label == "static-multigrid":
        opts["preconditioner"] = "multigrid"
    if method == "static" and dtype == "float32":
        opts["krylov"] = "gmres"  # BiCGStab breaks down in float32 on this plate (residual 0.11 at Δx = 1 mm)
    if method == "relaxation":
        opts["max_steps"] = 400_000
    res = study.run_plate(dx=dx, m=m, model="bond", method=method, solver_options=opts)
    q = res.quantities
    if method == "static":  # the fastest of REPEAT compiled solves (this machine's timings vary by ±30 %)
        for _ in range(REPEAT - 1):
            t0 = time.perf_counter()
            jax.block_until_ready(solve(res.scene, method, **opts))
            q["time_solve_s"] = min(q["time_solve_s"], time.perf_counter() - t0)
    out = {k: q[k] for k in ("particles", "bonds", "iterations", "residual", "converged", "error_l2", "error_l2_interior",
                              "time_setup_s", "time_compile_s", "time_solve_s")}
    out.update(dx=dx, m=m, method=label, dtype=dtype, rtol=rtol, bond_path=type(res.scene.bonds).__name__,
               peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    print("RESULT " + json.dumps(out))


def fem_curve(element, levels, dx_points=5e-4):
    """scikit-fem time-to-error for P1 or P2 on the graded holed mesh at resolutions n."""
    from skfem import (
        Basis,
        ElementTriP1,
        ElementTriP2,
        ElementVector,
        FacetBasis,
        LinearForm,
        condense,
        solve,
    )
    from skfem.models.elasticity import linear_elasticity

    from gpd_jax import fem, geometry

    ref = fem.plate_with_hole_fem()
    particles, sets = geometry.plate_with_hole(ref.side, ref.radius, dx_points, thickness=ref.thickness)
    pts = np.asarray(particles.x)[sets["plate"]]
    u_ref = ref.displacement_at(pts)
    el = ElementVector(ElementTriP1() if element == "P1" else ElementTriP2())
    rows = []
    for n in levels:
        times = []
        for _ in range(REPEAT):  # the fastest of REPEAT runs, as for gpd-jax's static solves
            t0 = time.perf_counter()
            mesh = fem.holed_square_mesh(ref.side, ref.radius, n)
            basis = Basis(mesh, el)
            K = linear_elasticity(*fem._lame(ref.E, ref.nu, ref.plane)).assemble(basis)

            @LinearForm
            def traction(v, w):
                return ref.sigma0 * v[1]

            f = traction.assemble(FacetBasis(mesh, el, facets="top"))
            u = solve(*condense(K, f, D=basis.get_dofs("bottom")), solver=fem._spd_solver)
            times.append(time.perf_counter() - t0)
        t = min(times)
        sol = fem.FEMSolution(mesh, basis, u, ref.E, ref.nu, ref.plane, ref.thickness, ref.sigma0, ref.side, ref.radius)
        err = float(np.linalg.norm(sol.displacement_at(pts) - u_ref) / np.linalg.norm(u_ref))
        rows.append({"element": element, "n": n, "dofs": int(basis.N), "time_solve_s": t, "error_l2": err})
        print(f"  FEM {element} n={n:>3}: {basis.N:>8} dofs, {t:8.3f} s, error {100 * err:.4f} %", flush=True)
    return rows


def pareto(points):
    """Indices of the points not dominated in (time, error)."""
    keep = []
    for i, (t, e) in enumerate(points):
        if not any((t2 <= t and e2 <= e) and (t2 < t or e2 < e) for t2, e2 in points):
            keep.append(i)
    return keep


def time_at_error(curve, error):
    """log-log interpolation of a FEM curve's time at a given error (None outside its range)."""
    c = sorted(curve, key=lambda r: r["error_l2"])
    e = np.log([r["error_l2"] for r in c])
    t = np.log([r["time_solve_s"] for r in c])
    if not e[0] <= np.log(error) <= e[-1]:
        return None
    return float(np.exp(np.interp(np.log(error), e, t)))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--dx", type=float, nargs="+", default=None)
    ap.add_argument("--m", type=float, nargs="+", default=None)
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    ap.add_argument("--dtypes", nargs="+", default=["float64", "float32"])
    ap.add_argument("--fem-levels", type=int, nargs="+", default=None)
    ap.add_argument("--max-seconds", type=float, default=600.0, help="skip relaxation beyond Δx where static took this long / 20")
    ap.add_argument("--out", default=str(RESULTS / "time_vs_error.json"))
    ap.add_argument("--worker", nargs=4, metavar=("DX", "M", "METHOD", "DTYPE"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        dx, m, method, dtype = args.worker
        worker(float(dx), float(m), method, dtype)
        return
    dxs = args.dx or ([1e-3, 5e-4] if args.quick else [1e-3, 5e-4, 2.5e-4, 1.25e-4])
    ms = args.m or ([3.0] if args.quick else [2.0, 3.0, 4.0])
    levels = args.fem_levels or ([2, 4, 8, 16] if args.quick else [2, 4, 8, 16, 32, 64])

    print("scikit-fem (mesh + assembly + direct solve):")
    fem_rows = fem_curve("P1", levels) + fem_curve("P2", levels[:-1] if len(levels) > 3 else levels)

    rows = []
    header = f"{'dx mm':>6} {'m':>3} {'method':>10} {'dtype':>7} {'N':>7} {'iters':>7} {'solve s':>9} {'compile s':>9} {'MB':>7} {'error %':>8} {'FEM P1 s at same error':>23}"
    print("\n" + header, flush=True)
    for dtype in args.dtypes:
        for dx in dxs:
            for m in ms:
                for method in args.methods:
                    static = [r for r in rows if (r["dx"], r["m"], r["method"], r["dtype"]) == (dx, m, "static", dtype)]
                    if method == "relaxation" and static and 20 * static[0]["time_solve_s"] > args.max_seconds:
                        print(f"{dx * 1e3:>6.3f} {m:>3.0f} {method:>10} {dtype:>7}  skipped (estimated > --max-seconds)")
                        continue
                    cmd = [sys.executable, __file__, "--worker", str(dx), str(m), method, dtype]
                    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
                    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
                    if proc.returncode or not line:
                        print(f"{dx * 1e3:>6.3f} {m:>3.0f} {method:>10} {dtype:>7}  FAILED: {proc.stderr.strip().splitlines()[-1:]}")
                        continue
                    r = json.loads(line[0][7:])
                    t_fem = time_at_error([f for f in fem_rows if f["element"] == "P1"], r["error_l2"])
                    r["fem_p1_time_at_error_s"] = t_fem
                    rows.append(r)
                    fem_s = "outside P1 range" if t_fem is None else f"{t_fem:.3f} ({r['time_solve_s'] / t_fem:.2f}x)"
                    print(f"{dx * 1e3:>6.3f} {m:>3.0f} {method:>10} {dtype:>7} {r['particles']:>7} {r['iterations']:>7} "
                          f"{r['time_solve_s']:>9.3f} {r['time_compile_s']:>9.2f} {r['peak_rss_mb']:>7.0f} "
                          f"{100 * r['error_l2']:>8.3f} {fem_s:>23}", flush=True)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    pts = [(r["time_solve_s"], r["error_l2"]) for r in rows] + [(f["time_solve_s"], f["error_l2"]) for f in fem_rows]
    front = pareto(pts)
    labels = [f"gpd {r['method']} {r['dtype']} dx={r['dx'] * 1e3:g}mm m={r['m']:g}" for r in rows] + [
        f"FEM {f['element']} n={f['n']}" for f in fem_rows]
    print("\nPareto front (time, error):")
    for i in sorted(front, key=lambda i: pts[i][0]):
        print(f"  {pts[i][0]:9.3f} s  {100 * pts[i][1]:8.4f} %  {labels[i]}")
    out.write_text(json.dumps({"gpd": rows, "fem": fem_rows, "pareto": [labels[i] for i in front],
                                   "note": "timings on a 2-core machine shared with other jobs unless stated"}, indent=1))
    print(f"wrote {out}")
    plot(rows, fem_rows, [labels[i] for i in front], out.with_suffix(".png"))


def plot(rows, fem_rows, front, path):
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, ax = plt.subplots(figsize=(7, 4.5))
    marks = {("static", "float64"): "o", ("static", "float32"): "v", ("static-multigrid", "float64"): "D",
             ("static-multigrid", "float32"): "d", ("relaxation", "float64"): "s", ("relaxation", "float32"): "^"}
    for key, mk in marks.items():
        sel = [r for r in rows if (r["method"], r["dtype"]) == key]
        if sel:
            ax.scatter([r["time_solve_s"] for r in sel], [r["error_l2"] for r in sel], marker=mk, label=f"gpd-jax {key[0]} {key[1]}")
    for el in ("P1", "P2"):
        sel = sorted((f for f in fem_rows if f["element"] == el), key=lambda f: f["time_solve_s"])
        ax.plot([f["time_solve_s"] for f in sel], [f["error_l2"] for f in sel], "k-" if el == "P1" else "k--", marker=".",
                label=f"scikit-fem {el}")
    pts = [(r["time_solve_s"], r["error_l2"], f"gpd {r['method']} {r['dtype']} dx={r['dx'] * 1e3:g}mm m={r['m']:g}") for r in rows]
    pts += [(f["time_solve_s"], f["error_l2"], f"FEM {f['element']} n={f['n']}") for f in fem_rows]
    fp = sorted((p for p in pts if p[2] in front), key=lambda p: p[0])
    ax.step([p[0] for p in fp], [p[1] for p in fp], "r:", where="post", label="Pareto front")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time after compilation [s]")
    ax.set_ylabel("relative L2 error of u vs converged FEM")
    ax.set_title("plate with a hole: time against error")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

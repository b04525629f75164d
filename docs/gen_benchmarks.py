"""Write docs/benchmarks.md from the committed benchmark results in benchmarks/results/.

    python docs/gen_benchmarks.py            # rewrite docs/benchmarks.md
    python docs/gen_benchmarks.py --check    # exit 1 if docs/benchmarks.md is out of date

Every number on the page comes from a JSON file. Files this script knows get a table of their
own; any other ``*.json`` file in benchmarks/results/ (or a subfolder) gets a generic table, so
a new benchmark appears on the page without a change here. Standard library only.
"""

from __future__ import annotations

import argparse
import ast
import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
PAGE = ROOT / "docs" / "benchmarks.md"


# --- formatting ---------------------------------------------------------------------------------


def num(x, digits: int = 4) -> str:
    """A number with ``digits`` significant digits; other values as text."""
    if isinstance(x, bool) or x is None:
        return {True: "yes", False: "no", None: "–"}[x]
    if isinstance(x, int):
        return f"{x:,}".replace(",", " ") if abs(x) >= 10_000 else str(x)
    if isinstance(x, float):
        if not math.isfinite(x):
            return str(x)
        if x == 0:
            return "0"
        if 1e-3 <= abs(x) < 1e6:
            return f"{x:.{digits}g}"
        return f"{x:.{max(digits - 1, 1)}e}"
    if isinstance(x, list | tuple):
        if len(x) > 6:
            return f"{len(x)} values"
        return ", ".join(f"[{num(v, digits)}]" if isinstance(v, list | tuple) else num(v, digits) for v in x)
    if isinstance(x, dict):
        return "; ".join(f"{k}: {num(v, digits)}" for k, v in x.items())
    return str(x).replace("|", "\\|").replace("\n", " ")


def pct(x, digits: int = 3) -> str:
    """A fraction as a percentage with ``digits`` significant digits (trailing zeros kept)."""
    return f"{100 * x:#.{digits}g}".rstrip(".") + " %"


def ms(x) -> str:
    return f"{1e3 * x:.3g} ms"


def table(header: list[str], rows: list[list]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(c if isinstance(c, str) else num(c) for c in row) + " |" for row in rows]
    return "\n".join(out) + "\n"


def flat(d: dict, prefix: str = "") -> dict:
    """Nested dicts flattened to dotted keys (lists kept as values)."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flat(v, key + "."))
        else:
            out[key] = v
    return out


def generic(data) -> str:
    """Any JSON: scalars in a key/value table, each list of records as a table of its own."""
    scalars, tables = {}, []

    def cell(v):
        if isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            return f"{len(v)} records"
        return num(v)

    def walk(x, path):
        if isinstance(x, dict):
            for k, v in x.items():
                walk(v, f"{path}.{k}" if path else str(k))
        elif isinstance(x, list) and x and all(isinstance(r, dict) for r in x):
            rows = [flat({k: v for k, v in r.items() if not (isinstance(v, list) and v and all(isinstance(y, dict) for y in v))}) for r in x]
            keys = []
            for r in rows:
                keys += [k for k in r if k not in keys]
            tables.append((path, table([f"`{k}`" for k in keys], [[cell(r.get(k)) for k in keys] for r in rows])))
            for i, r in enumerate(x):
                for k, v in r.items():
                    if isinstance(v, list) and v and all(isinstance(y, dict) for y in v):
                        walk(v, f"{path}[{i}].{k}")
        else:
            scalars[path or "value"] = x

    walk(data, "")
    parts = [table(["key", "value"], [[f"`{k}`", cell(v)] for k, v in scalars.items()])] if scalars else []
    parts += [(f"**{path}**\n\n" if path else "") + t for path, t in tables]
    return "\n".join(parts) or "_(no data)_\n"


# --- the known results --------------------------------------------------------------------------


def convergence(d):
    out = []
    for study, label in (("delta", "δ → 0 at fixed m = 3 (Δx and δ shrink together)"), ("m", "m = δ/Δx at fixed Δx")):
        rows = [r for r in d["rows"] if r["study"] == study]
        if not rows:
            continue
        out.append(f"**{label}**\n")
        out.append(table(["model", "Δx [mm]", "m", "particles", "L2 error", "L2 error, interior", "Kt", "FEM Kt", "Kt error"],
                         [[r["model"], num(1e3 * r["dx"]), num(r["m"]), r["particles"], pct(r["error_l2"]), pct(r["error_l2_interior"]),
                           num(r["kt"]), num(r["fem_kt"]), pct(r["kt"] / r["fem_kt"] - 1, 2)] for r in rows]))
    orders = d.get("orders", {})
    if orders:
        out.append("Observed order of the L2 error in δ (least-squares fit over the δ study):\n")
        out.append(table(["model", "order (fit)", "local orders", "monotone"],
                         [[k, num(v["fit"], 3), num([round(x, 2) for x in v["local"]]), num(v["monotone"])] for k, v in orders.items()]))
    rows = d.get("rows_3d", [])
    if rows:
        out.append("**3-D plate** (5 mm thick, ν = 1/4, m = 3, static solve, against `fem.plate_with_hole_fem_3d`; "
                   f"`{d.get('command_3d', 'python benchmarks/convergence.py --dim 3')}`, commit "
                   + ", ".join(sorted({str(r.get("commit")) for r in rows})) + "; wall times on the shared 2-core host)\n")
        out.append(table(["model", "Δx [mm]", "layers", "particles", "L2 error", "L2 error, interior", "Kt", "FEM Kt",
                          "preconditioner", "iterations", "compile + solve [s]"],
                         [[r["model"], num(1e3 * r["dx"]), round(5e-3 / r["dx"]), r["particles"], pct(r["error_l2"]),
                           pct(r["error_l2_interior"]), num(r["kt"]), num(r["fem_kt"]), r.get("preconditioner", "–"),
                           r["iterations"], num(r["time_solve_s"], 3)] for r in rows]))
        orders = d.get("orders_3d", {})
        if orders:
            out.append("Observed order of the 3-D L2 error in δ:\n")
            out.append(table(["model", "order (fit)", "local orders", "monotone"],
                             [[k, num(v["fit"], 3), num([round(x, 2) for x in v["local"]]), num(v["monotone"])] for k, v in orders.items()]))
    return "\n".join(out)


def preconditioners(d):
    rows = d["rows"]
    by = {(r["model"], r["dx"], r["preconditioner"]): r for r in rows}
    cases = sorted({(r["model"], r["dx"]) for r in rows}, key=lambda c: (c[0], -c[1]))
    body = []
    for model, dx in cases:
        j, m = by.get((model, dx, "jacobi")), by.get((model, dx, "multigrid"))
        cell = lambda r: f"{r['iterations']}, {r['time_solve_s']:.3g} s" if r else "–"
        comp = lambda r: f"{r['time_compile_s']:.2g} s" if r else "–"
        body.append([model, num(1e3 * dx), (j or m)["particles"], cell(j), cell(m), f"{comp(j)} / {comp(m)}"])
    note = f"_{d['note']}_\n\n" if d.get("note") else ""
    return note + table(["model", "Δx [mm]", "particles", "Jacobi: iterations, solve", "multigrid: iterations, solve", "compile (Jacobi / multigrid)"], body)


def preconditioners_3d(d):
    by = {(r["n"], r["preconditioner"]): r for r in d["rows"]}
    cell = lambda r: f"{r['iterations']}, {r['time_solve_s']:.3g} s" if r else "–"
    body = [[f"{n}³", next(r for (k, _), r in by.items() if k == n)["particles"], cell(by.get((n, "jacobi"))), cell(by.get((n, "multigrid")))]
            for n in sorted({n for n, _ in by})]
    note = f"_{d['note']}_\n\n" if d.get("note") else ""
    return note + table(["cube", "particles", "Jacobi: iterations, solve", "multigrid: iterations, solve"], body)


def preconditioners_plate_3d(d):
    cell = lambda r: f"{r['iterations']}, {r['time_solve_s']:.3g} s wall, {r['cpu_solve_s']:.3g} s CPU" if r else "–"  # noqa: E731
    by = {(r["model"], r["preconditioner"]): r for r in d["rows"]}
    models = list(dict.fromkeys(r["model"] for r in d["rows"]))
    body = [[m, by.get((m, "jacobi"), by.get((m, "multigrid")))["particles"], by.get((m, "jacobi"), by.get((m, "multigrid")))["krylov"],
             cell(by.get((m, "jacobi"))), cell(by.get((m, "multigrid")))] for m in models]
    note = f"_{d['note']}_\n\n" if d.get("note") else ""
    return note + table(["model", "particles", "Krylov", "Jacobi: iterations, solve", "multigrid: iterations, solve"], body)


def time_vs_error(d):
    out = [table(["method", "dtype", "Δx [mm]", "m", "particles", "L2 error", "iterations", "compile", "solve", "FEM P1 at that error", "ratio"],
                 [[r.get("method", "static"), r.get("dtype", ""), num(1e3 * r["dx"]), num(r["m"]), r["particles"], pct(r["error_l2"]),
                   r["iterations"], f"{r['time_compile_s']:.2g} s", f"{r['time_solve_s']:.3g} s",
                   f"{r['fem_p1_time_at_error_s']:.3g} s" if r.get("fem_p1_time_at_error_s") else "–",
                   f"{r['time_solve_s'] / r['fem_p1_time_at_error_s']:.3g}×" if r.get("fem_p1_time_at_error_s") else "–"] for r in d["gpd"]])]
    out.append("scikit-fem on the same plate (mesh, assembly and direct solve):\n")
    out.append(table(["element", "n", "dofs", "time", "L2 error"],
                     [[r["element"], r["n"], r["dofs"], f"{r['time_solve_s']:.3g} s", pct(r["error_l2"])] for r in d["fem"]]))
    return "\n".join(out)


def throughput(d):
    meta = d.get("meta", {})
    out = []
    if meta:
        out.append(f"Measured peak of the host: {num(meta.get('peak_gflops'), 3)} GFLOP/s, {num(meta.get('peak_gbs'), 3)} GB/s; "
                   f"{meta.get('cpu_count', '?')} CPU cores, jax {meta.get('jax', '?')}, {meta.get('dtype', '')}.\n")
    load = any("load" in r for r in d["rows"] + d.get("verlet", []))
    load_cell = lambda r: [f"{r['load'][0]:.1f}" if "load" in r else "–"] if load else []  # noqa: E731  (1-min load average)
    out.append(table(["dim", "N", "model", "path", "bonds", "compile", "f(u)", "CPU", "bonds/s", "GFLOP/s", "GB/s"] + ["load"] * load,
                     [[r["dim"], r["n"], r["model"], r["path"], r["bonds"], f"{r['compile_s']:.2g} s", ms(r["time_s"]),
                       ms(r["cpu_s"]) if "cpu_s" in r else "–", f"{r['bond_rate'] / 1e6:.0f} M", num(r.get("gflops"), 3),
                       num(r.get("gbs"), 3)] + load_cell(r) for r in d["rows"]]))
    if d.get("ratios"):
        out.append("Bond rate against SciPy's CSR product of the same linear operator (bond-based f(u)):\n")
        out.append(table(["dim", "N", "path", "× SciPy"], [[r["dim"], r["n"], r["path"], f"{r['ratio']:.2f}×"] for r in d["ratios"]]))
    if d.get("verlet"):
        out.append("Bond-based velocity-Verlet step (per step, minimum of the repeats; CPU: the process's CPU time, all threads):\n")
        out.append(table(["dim", "N", "path", "bonds", "step", "CPU", "bonds/s"] + ["load"] * load,
                         [[r["dim"], r["n"], r["path"], r["bonds"], ms(r["step_s"]), ms(r["cpu_step_s"]),
                           f"{r['bond_rate'] / 1e6:.0f} M"] + load_cell(r) for r in d["verlet"]]))
    if load:
        out.append("load: the host's 1-minute load average after the row's timing (2 cores).\n")
    return "\n".join(out)


def bond_sums(d):
    rows = d["rows"]
    keys = sorted({(r["dim"], r["n"], r["model"], r["what"]) for r in rows}, key=lambda k: (k[0], k[1], k[2], k[3]))
    by = {(r["dim"], r["n"], r["model"], r["what"], r["variant"]): r["time_s"] for r in rows}
    variants = sorted({r["variant"] for r in rows})
    body = []
    for k in keys:
        t = [by.get(k + (v,)) for v in variants]
        ratio = f"{t[0] / t[1]:.2f}×" if len(t) == 2 and None not in t else "–"
        body.append([k[0], k[1], k[2], k[3]] + [ms(x) if x is not None else "–" for x in t] + [ratio])
    return table(["dim", "N", "model", "what"] + variants + [f"speed-up ({variants[0]} / {variants[1]})" if len(variants) == 2 else "ratio"], body)


def scaling(d):
    out = [table(["N", "path", "bonds", "matvec"], [[r["n"], r["path"], r["bonds"], ms(r["matvec_s"])] for r in d["matvec"]])]
    out.append(table(["Δx [mm]", "N", "preconditioner", "iterations", "solve", "compile"],
                     [[num(1e3 * r["dx"]), r["n"], r["preconditioner"], r["iterations"], f"{r['solve_s']:.3g} s", f"{r['compile_s']:.2g} s"] for r in d["plate"]]))
    f = d.get("fits", {})
    out.append("Fitted exponents: " + "; ".join(f"{k} N^{v:.2f}" for k, v in f.items()) + ".\n")
    prof = d.get("profile", {})
    if prof:
        out.append("Where the default plate's static solve spends its time (each part timed alone in a compiled loop, so the parts need not add up):\n")
        out.append(table(["preconditioner", "solve", "iterations", "operator applications", "operator total", "V-cycles total", "bond data set-up", "residuals", "rest"],
                         [[k, ms(p["solve_s"]), p["iterations"], p["operators"], ms(p["operator_total_s"]), ms(p.get("vcycle_total_s", 0.0)),
                           ms(p["bond_data_s"]), ms(p["residual_evals_s"]), ms(p["rest_s"])] for k, p in prof.items()]))
    return "\n".join(out)


def relaxation_vs_static(d):
    s, r = d["static"], d["relaxation"]
    return table(["method", "rtol", "particles", "iterations", "L2 error", "solve"],
                 [["static", num(s["rtol"]), s["particles"], s["iterations"], pct(s["error_l2"]), f"{s['time_solve_s']:.3g} s"],
                  ["relaxation", num(r["rtol"]), r["particles"], r["iterations"], pct(r["error_l2"]), f"{r['time_solve_s']:.3g} s"]]) + \
        f"\nRelaxation / static: {d['ratio_relaxation_to_static']:.3g}× at Δx = {1e3 * d['dx']:g} mm.\n"


def gradient_check(d):
    return (f"Plate with a hole at Δx = {1e3 * d['dx']:g} mm, m = {d['m']:g}, {d['dtype']}, static solve (rtol {num(d['rtol'])}); "
            f"output: {d['output']}.\n\n"
            + table(["parameter", "model", "value", "jax.grad", "central difference", "h", "relative difference"],
                    [[r["parameter"], r["model"], num(r["value"]), num(r["ad"], 10), num(r["fd"], 10), num(r["h"]), f"{r['rel_error']:.1e}"] for r in d["rows"]]))


def calibration(files):
    body = []
    for name, d in files:
        truth, fit = d["truth"], d["fitted"]
        dx = d["dx"]
        rel = lambda k: f"{100 * (fit[k] / truth[k] - 1):+.2f} %"
        horizon = f"{fit['horizon'] / dx:.4g}Δx" if "horizon" in fit else "3Δx (fixed)"
        steps = f"{d['steps']}" + (f" + {d['refined_steps']}" if d.get("refined_steps") else "")
        loss = d["loss_refined"] if d.get("loss_refined") else d["loss"]
        body.append([f"`{name}`", d["model"], num(1e3 * dx), ", ".join(d["params"]), f"{fit['E'] / 1e9:.5g} GPa ({rel('E')})",
                     f"{fit['nu']:.5g} ({rel('nu')})", horizon, steps, f"{num(d['loss'][0], 3)} → {num(loss[-1], 3)}", f"{d['time_s']:.0f} s"])
    return table(["run", "model", "Δx [mm]", "fitted", f"E (truth {files[0][1]['truth']['E'] / 1e9:g} GPa)", f"ν (truth {files[0][1]['truth']['nu']:g})",
                  "δ", "L-BFGS steps", "misfit start → end", "wall time"], body)


def compile_time(d):
    rows = [[num(1e3 * r["dx"]), r["particles"], f"{r['cold']['compile_s']:.2f} s", f"{r['warm']['compile_s']:.2f} s",
             f"{r['warm']['trace_s']:.2f} / {r['warm']['lower_s']:.2f} / {r['warm']['xla_compile_or_load_s']:.2f} s",
             f"{r['warm']['solve_s']:.3g} s"] for r in d["rows"]]
    return (f"Static solve of the plate ({d['model']}, m = {num(d['m'])}, preconditioner {d['preconditioner']}), each case in a "
            "process of its own: cold (empty persistent cache) and warm (a second process, programs loaded from the cache).\n\n"
            + table(["Δx [mm]", "particles", "cold compile", "warm compile", "warm: trace / lower / load", "solve"], rows))


def call_overhead(d):
    rows = [[r["method"] + (f", {r['steps']} steps" if "steps" in r else ""), f"{r['median_solve_s']:.3g} s", f"{r['median_jit_s']:.3g} s",
             pct(r["outside_fraction"], 2), f"{r['swapped_E_solve_s']:.3g} s"] for r in d["rows"]]
    return (f"The plate at Δx = {1e3 * d['dx']:g} mm ({d['particles']} particles, {d['model']}): a repeated `gpd.solve` against the same "
            f"work inside one compiled call, medians of {d['repeats']} calls; the fraction outside the compiled program is of CPU "
            "time (negative: within the noise).\n\n"
            + table(["solve", "gpd.solve", "one compiled call", "outside", "E swapped in as a Python float"], rows))


def damage_step(d):
    cpu = all("cpu_ratio" in r for r in d["rows"])
    rows = [[r["model"], r["path"], r["particles"], r["bonds"], ms(r["elastic_step_s"]), ms(r["damage_step_s"]), f"{r['ratio']:.2f}×"]
            + ([ms(r["elastic_cpu_step_s"]), ms(r["damage_cpu_step_s"]), f"{r['cpu_ratio']:.2f}×"] if cpu else [])
            for r in d["rows"]]
    return (f"The glass plate of `gpd.scenes.crack_branching` at Δx = {1e3 * d['dx']:g} mm, one Verlet step without and with its "
            f"damage model ({d.get('note', '')}).\n\n"
            + table(["model", "path", "particles", "bonds", "elastic step", "step with damage", "ratio"]
                    + (["elastic CPU", "damage CPU", "CPU ratio"] if cpu else []), rows))


def griffith(d):
    rows = [[r["model"], f"{1e3 * r['dx']:g} mm", f"{1e3 * r['horizon']:g} mm", f"{r['a_over_delta']:.1f}", r["particles"],
             f"{1e-6 * r['sigma_onset']:.4f}", f"{r['onset_ratio']:.3f}", f"{1e-6 * r['sigma_advance']:.4f}", f"{r['advance_ratio']:.3f}"]
            for r in d["rows"]]
    r0 = d["rows"][0]
    return (f"The centre crack of `gpd.scenes.centre_crack` (a = {1e3 * r0['half_length']:g} mm, a W × W plate with "
            f"W = {d['width_ratio']:g} a) under quasi-static load steps, against σ_G = {1e-6 * r0['sigma_griffith']:.4f} MPa, "
            f"Griffith's stress with Feddersen's finite-width correction ({d['reference']}). Onset: the first bonds beyond the "
            f"tips break; advance: both tips have moved a spacing ({100 * d['increment']:g} % load increments).\n\n"
            + table(["model", "Δx", "δ", "a / δ", "particles", "σ onset [MPa]", "onset / σ_G", "σ advance [MPa]", "advance / σ_G"],
                    rows))


def statmech(d):
    plate = [[f"{1e3 * r['dx']:g} mm", r["kernel"], num(r["width_over_spacing"]), f"{1e3 * r['width']:.3g} mm",
              f"{1e3 * r['band']:.3g} mm", pct(r["error_lattice_gpd"]), pct(r["error_lattice_gpd_all"]), pct(r["error_lattice_fem"]),
              pct(r["error_gpd_fem"])] for r in d["rows"]]
    gpd = ", ".join(f"{num(g['particles'])} particles at Δx = {1e3 * g['dx']:g} mm" for g in d["gpd"])
    cb = [[r["kernel"], num(r["width_over_spacing"]), f"{r['error']:.2e}", f"{r['kinetic_stress_max']:.1e}"] for r in d["cauchy_born"]]
    bal = [[num(r["dt"]), f"{r['continuity_error']:.3e}", f"{r['momentum_error']:.3e}"] for r in d["balance"]]
    return (f"The reference plate as a triangular spring lattice of {num(d['atoms'])} atoms (spacing {1e3 * d['spacing']:.4g} mm, "
            f"static sparse solve {d['time_lattice_solve_s']:.0f} s), coarse-grained with width w to the particles of the bond-based "
            f"GPD plate ({gpd}; m = {num(d['m'])}; the lattice's material from `statmech.bond_based`). Relative L2 difference of u "
            "away from the hole and the edges (band max(δ, w)), over the whole plate, and each against FEM.\n\n"
            + table(["GPD Δx", "kernel", "w / a", "w", "band", "lattice − GPD", "whole plate", "lattice − FEM", "GPD − FEM"], plate)
            + "\n\nCauchy–Born: the Hardy stress of a lattice under a homogeneous deformation against the analytic lattice stress, "
            "and the kinetic stress at zero temperature (uniform velocity).\n\n"
            + table(["kernel", "δ / a", "Hardy stress rel. error", "largest σ_k component"], cb)
            + "\n\nBalance along a velocity Verlet trajectory (thermal springs and Lennard-Jones, Wendland C2, δ = 3a): central "
            "differences of ρ and P against the right-hand sides of Eq. 10 and Eq. 53.\n\n"
            + table(["Δt", "continuity rel. error", "momentum rel. error"], bal))

def fracture(d):
    def mm(v):
        return "–" if v is None else f"{1e3 * v:.1f} mm"

    def us(v):
        return "–" if v is None else f"{1e6 * v:.1f} µs"

    rows = []
    for r in d["rows"]:
        glass = r.get("material", "soda-lime") + ("" if r.get("material_values_read", True) else " (recalled values)")
        speed = "–" if r["max_speed"] is None else f"{r['max_speed']:.0f} m/s ({r['max_speed_over_rayleigh']:.2f} c_R)"
        if r["centre_line_fails_at_once"]:
            outcome = f"the centre line fails at once at {us(r['centre_line_failure_time'])}"
        else:
            outcome = "–" if not r["branched"] else f"x = {mm(r['branch_x'])}, t = {us(r['branch_time'])}"
        star = r.get("centre_line_failure_stress_Pa")
        rows.append([glass, f"{r['stress_Pa'] / 1e6:g} MPa", "–" if star is None else f"{star / 1e6:.1f} MPa",
                     "–" if r.get("static_K_over_toughness") is None else f"{r['static_K_over_toughness']:.1f}",
                     r["particles"], f"{1e3 * r['dx']:g} mm", us(r["t_end"]), f"{r['wall_s']:.0f} s",
                     f"{r['rayleigh_speed']:.0f} m/s", speed, us(r["initiation_time"]), outcome, r["tips_at_end"]])
    ref = d.get("reference", {})
    read = "; ".join(f"{k}: {v}" for k, v in ref.get("read", {}).items())
    recalled = ref.get("recalled", {})
    checked = ("checked against its text" if ref.get("checked_against_text")
               else f"not checked against its text: read were {read}. Not read: {ref.get('not_read', '')}. Recalled, not "
                    f"checked: {recalled.get('note', '')}; c_R = {num(recalled.get('rayleigh_speed_m_s'))} m/s, measured "
                    f"crack speed {num(recalled.get('measured_crack_speed_m_s'))} m/s")
    return (f"The glass plate of `gpd.scenes.crack_branching` under a step tension, bond-based (ν = 1/3, plane stress), "
            f"δ = {1e3 * d['rows'][0]['horizon']:g} mm; σ* = E s0 / (2(1 − ν²)) is the step above which the waves from the "
            "two edges break the centre line at once where they meet; K/K_c = σ√(πa)/√(E G0) with a = 50 mm (the notch, "
            f"static); {d.get('note', '')}. The figure is `benchmarks/results/{d.get('figure', 'fracture.png')}`.\n\n"
            + table(["glass", "σ", "σ*", "K/K_c", "particles", "Δx", "simulated", "wall", "c_R", "largest tip speed",
                     "crack starts", "first branching", "tips at the end"], rows)
            + f"\n\nReference: {ref.get('source', '')}, {checked}.\n")


def sharding(d):
    out = [f"Slabs of the grid stencil over forced CPU devices ({d['meta']['note']}).\n",
           "**Halo bytes per force evaluation** (float64, reach 3: 3 planes of (u, V) each way across every cut; "
           "counted from the geometry):\n",
           table(["grid", "P = 1", "P = 2", "P = 4", "P = 8", "most out of one device, P = 8"],
                 [["×".join(map(str, g)), *[f"{r['total']:,}" for r in rows], f"{rows[-1]['per_device']:,}"]
                  for g, rows in _by_grid(d["halo"]).items()]),
           "\n**Checked against the compiled program** (the collective-permutes' operands of `grid_force`; the "
           "particle layout adds one all-reduce of the force (N, d)), and times per force evaluation:\n",
           table(["grid", "P", "halo [B], counted", "collective-permute [B]", "all-reduce [B]", "grid layout",
                  "particle layout", "internal_force, one device"],
                 [["×".join(map(str, r["grid"])), r["shards"], f"{r['analytic']['total']:,}",
                   f"{r['grid_layout']['collective_permute_bytes']:,}", f"{r['particle_layout']['all_reduce_bytes']:,}",
                   ms(r.get("grid_force_s")) if "grid_force_s" in r else "–",
                   ms(r.get("particle_force_s")) if "particle_force_s" in r else "–",
                   ms(r.get("single_device_force_s")) if "single_device_force_s" in r else "–"] for r in d["rows"]]),
           "\n**Memory per particle per device** (bytes of the arrays' shards on device 0 over N / P):\n",
           table(["grid", "P", "ShardedForce", "scene of shard()", "unsharded scene"],
                 [["×".join(map(str, r["grid"])), r["shards"], f"{r['sharded_force_bytes_per_particle']:.0f}",
                   f"{r['shard_scene_bytes_per_particle']:.0f}", f"{r['scene_bytes_per_particle']:.0f}"] for r in d["memory"]]),
           f"\n**Verlet step** of the plate with a hole through `shard()` (Δx = {1e3 * d['plate_dx']:g} mm; 4 devices "
           f"against one: {d['verlet_rel_diff_4']:.1e} relative):\n",
           table(["P", "particles", "bonds", "step", "step, CPU time"],
                 [[r["shards"], r["particles"], r["bonds"], ms(r["step_s"]), ms(r["cpu_step_s"]) if "cpu_step_s" in r else "–"]
                  for r in d["verlet"]])]
    p = d["projection"]
    a = p["assumed"]
    out.append(f"\n**Projection**: one Verlet step of a bond-based cube of {a['particles']:.0e} particles ({p['side']}³ nodes, "
               f"δ = 3Δx, K = {p['slots']} slots) on {a['gpus']} GPUs of {a['gpu_memory_GB']} GB in slabs of "
               f"{p['particles_per_gpu']:.3g} particles; bond sums memory-bound at {a['hbm_GBs']:g} GB/s (H100 HBM3), "
               f"{a['bytes_per_slot']} B per slot as the stencil's loop moves them (≥ {a['bytes_per_slot_min']} B: the "
               f"coefficient alone; {p['gpu_slot_rate']:.3g} slots/s per GPU, against "
               + (f"{p['cpu_slot_rate_measured']:.3g} measured here on one forced CPU device" if p.get("cpu_slot_rate_measured")
                  else "no CPU rate measured") + f"); {1e6 * a['latency_s']:g} µs per exchange. Assumed, not measured on a GPU.\n")
    out.append(table(["network", "bond sums", "(lower bound)", "halo per GPU", "halo time", "all-reduce of f per GPU",
                      "all-reduce time", "step, grid layout", "step, particle layout"],
                     [[t["network"], ms(t["compute_s"]), ms(t["compute_min_s"]), f"{t['halo_bytes_per_gpu'] / 1e6:.1f} MB",
                       ms(t["halo_s"]), f"{t['psum_bytes_per_gpu'] / 1e9:.2f} GB", ms(t["psum_s"]), ms(t["grid_layout_step_s"]),
                       ms(t["particle_layout_step_s"])] for t in p["terms"]]))
    m = p["memory"]
    out.append(f"\nMemory per GPU: bond coefficients {m['coefficients_GB']:.1f} GB, slab state {m['grid_layout_state_GB']:.1f} GB: "
               f"grid layout {m['grid_layout_GB']:.1f} GB ({'fits' if m['fits_grid_layout'] else 'does not fit'}); particle "
               f"layout with replicated (N, d) vectors {m['particle_layout_GB']:.1f} GB "
               f"({'fits' if m['fits_particle_layout'] else 'does not fit'}); the scene of `shard()`, whose bond data "
               f"(K, N) is replicated, {m['shard_scene_GB']:.0f} GB ({'fits' if m['fits_shard_scene'] else 'does not fit'}).")
    if "gather" in d:
        out.append(_sharding_gather(d))
    return "\n".join(out)


def _sharding_gather(d):
    g = d["gather"]
    meta = d["meta"]
    load = meta.get("load_average_gather", meta["load_average"])
    rows = [[r["bonds"], r["layout"], r["shards"], f"{r['rows']:,}", r.get("block", "–"), r.get("halo_rows", "–"),
             ms(r["force_s"]), ms(r["step_s"]), ms(r["cpu_step_s"]), f"{r['collectives']['collective_permute_bytes']:,}",
             f"{r['collectives']['all_reduce_bytes']:,}", f"{r['collectives'].get('all_gather_bytes', 0):,}",
             f"{r['rel_diff']:.1e}"] for r in g["rows"]]
    xla = ("XLA's automatic partitioning of the gather path (`gpd_jax._xla_partition.partition`: every particle-axis "
           "array sharded, the particle count padded to a multiple of P, GSPMD's collectives)" if g["xla_partition"]
           else "XLA's automatic partitioning: not measured (no `gpd_jax._xla_partition` in this run)")
    return (f"\n**Both bond paths sharded**: the plate with a hole (Δx = {1e3 * g['plate_dx']:g} mm, "
            f"{g['rows'][0]['particles']:,} particles) on one device, through `shard()` (the stencil's slabs; the "
            f"neighbour list's particle blocks sorted along x, B particles each, H rows per halo), and {xla}; "
            f"`{meta.get('command_gather', meta['command'])}`, load average {load[0]:.1f} on {meta['cpu_count']} cores. "
            "Bytes of the collectives of the compiled force (the permutes over all their device pairs); the "
            "relative difference of the force from the first row of its bond path. Forced CPU devices share "
            "the cores: the times show the overhead of each layout, not a speed-up.\n\n"
            + table(["bonds", "layout", "P", "rows", "B", "H", "force", "Verlet step", "step, CPU time",
                     "collective-permute [B]", "all-reduce [B]", "all-gather [B]", "rel. diff"], rows))


def _by_grid(rows):
    out = {}
    for r in rows:
        out.setdefault(tuple(r["grid"]), []).append(r)
    return out


def sharding_xla(d):
    def coll(c):
        return f"{c['all-gather']} / {c['all-reduce']} / {c['collective-permute']}"

    def static(r, f):  # a static solve that did not compile: its error, below the table
        return f(r) if "static_error" not in r else "failed"

    rows = [[r.get("path", "gather"), r["layout"], r["shards"], f"{r['rows']:,}", f"{r['scene_bytes_per_particle']:.0f}",
             static(r, lambda r: f"{r['static_memory_per_particle']:.0f}"), f"{r['verlet_memory_per_particle']:.0f}",
             ms(r["force_s"]), ms(r["step_s"]), ms(r["cpu_step_s"]), coll(r["force_collectives"]),
             static(r, lambda r: coll(r["static_collectives"])), coll(r["verlet_collectives"]), f"{r['rel_diff']:.1e}"]
            for r in d["rows"]]
    errors = "".join(f"\n\nThe static solve of `{r.get('path', 'gather')}` `{r['layout']}` at P = {r['shards']} did not "
                     f"compile: `{r['static_error'].splitlines()[0][:200]}`." for r in d["rows"] if "static_error" in r)
    sizes = d.get("sizes") or {"gather": {k: d[k] for k in ("particles", "bonds", "capacity")}}
    paths = "; ".join(f"{path}: {s['bonds']:,} bonds, K = {s['capacity']}"
                      + (f", G = {s['nodes']:,} nodes" if "nodes" in s else "") for path, s in sizes.items())
    return (f"The plate with a hole on both bond paths (Δx = {1e3 * d['dx']:g} mm, N = {d['particles']:,}; {paths}) "
            f"on {d['devices']} forced CPU devices sharing the host's "
            f"{d.get('cpus', '?')} cores (load {d.get('load', '?')}): the times show each layout's overhead, not a "
            "speed-up. `xla`: `gpd_jax._xla_partition.partition` (every particle-axis array in blocks of N'/P, on the "
            "stencil the (K, G') bond arrays in blocks of G'/P nodes; GSPMD's collectives); `blocks`: "
            "`gpd.distributed.shard` (gather: sorted particle blocks with halos; stencil: grid slabs with halo planes; "
            "the solvers' vectors and the bond data replicated); `none`: the scene on one device. Bytes per particle per device: the scene's arrays on device 0 "
            "(`addressable_shards`) and the compiled static solve's and Verlet run's arguments, temporaries and "
            "outputs per device (`memory_analysis()`), over N/P. Collectives: all-gather / all-reduce / "
            "collective-permute instructions in the compiled program.\n\n"
            + table(["path", "layout", "P", "rows", "scene B", "static solve B", "Verlet B", "force", "Verlet step",
                     "step, CPU", "force: AG / AR / CP", "static: AG / AR / CP", "Verlet: AG / AR / CP",
                     "force against one device"], rows) + errors)


KNOWN = {  # file name -> (title, command, formatter)
    "convergence.json": ("Convergence against FEM", "python benchmarks/convergence.py", convergence),
    "time_vs_error_quick.json": ("Time against error, against scikit-fem (quick run)",
                                 "python benchmarks/time_vs_error.py --quick --methods static static-multigrid --dtypes float64 --out benchmarks/results/time_vs_error_quick.json",
                                 time_vs_error),
    "time_vs_error.json": ("Time against error, against scikit-fem (full run)", "python benchmarks/time_vs_error.py", time_vs_error),
    "preconditioners.json": ("Static solve: Jacobi against multigrid", "python benchmarks/preconditioners.py", preconditioners),
    "preconditioners_3d.json": ("Static solve in 3-D: Jacobi against multigrid", "python benchmarks/preconditioners.py --dim 3 --sizes 16 24 32 48",
                                preconditioners_3d),
    "preconditioners_plate_3d.json": ("Static solve of the 3-D plate: Jacobi against multigrid",
                                      "python benchmarks/preconditioners.py --plate-3d", preconditioners_plate_3d),
    "relaxation_vs_static.json": ("Dynamic relaxation against the static solve", "python benchmarks/relaxation_vs_static.py", relaxation_vs_static),
    "gradient_check.json": ("Gradients against central differences", "python benchmarks/gradient_check.py", gradient_check),
    "throughput.json": ("Internal-force throughput: stencil, gather and SciPy", "python benchmarks/throughput.py", throughput),
    "throughput_2d_lowload.json": ("Internal-force throughput, 2-D, lightly loaded host", "python benchmarks/throughput.py", throughput),
    "throughput_3d.json": ("Internal-force throughput and the Verlet step, 3-D, bond radius 3.015 Δx (K = 122)",
                           "python benchmarks/throughput.py --sizes --sizes3d 1e5 --radius3d 3.015 --verlet-steps 100 --repeat 7 "
                           "--models bond --stencil-variants --out benchmarks/results/throughput_3d.json", throughput),
    "bond_sums.json": ("Gather bond sums: one pass against one jnp.sum per component", "python benchmarks/bond_sums.py", bond_sums),
    "scaling.json": ("Scaling with N", "python benchmarks/scaling.py", scaling),
    "compile_time.json": ("Compile time against N", "python benchmarks/compile_time.py", compile_time),
    "call_overhead.json": ("Call overhead of a repeated solve", "python benchmarks/call_overhead.py", call_overhead),
    "statmech.json": ("Statistical mechanics: the lattice plate against GPD, Cauchy–Born, balance", "python benchmarks/statmech.py",
                      statmech),
    "damage_step.json": ("The cost of damage per Verlet step", "python benchmarks/damage_step.py --models bond --repeats 3 --steps 20", damage_step),
    "griffith.json": ("Griffith's criterion: the onset of crack growth", "python benchmarks/griffith.py", griffith),
    "fracture.json": ("Dynamic crack branching in glass (Ha & Bobaru 2010)", "python benchmarks/fracture.py", fracture),
    "sharding.json": ("Several devices: halos, time per step, memory, and a projection to 10⁸ particles on 8 GPUs",
                      "python benchmarks/sharding.py", sharding),
    "sharding_xla.json": ("Both bond paths on several devices: XLA's automatic partitioning against shard()'s blocks and slabs",
                          "python benchmarks/sharding_xla.py --repeat 7 --steps 500", sharding_xla),
}

ORDER = ["convergence.json", "time_vs_error_quick.json", "time_vs_error.json", "preconditioners.json", "preconditioners_3d.json", "preconditioners_plate_3d.json",
         "relaxation_vs_static.json", "gradient_check.json", "calibration", "compile_time.json", "call_overhead.json", "throughput.json",
         "throughput_2d_lowload.json", "throughput_3d.json", "bond_sums.json", "scaling.json", "damage_step.json", "griffith.json", "statmech.json", "fracture.json",
         "sharding.json", "sharding_xla.json"]


def command_for(path: Path) -> str:
    """The script that writes an unknown results file, by the naming convention of benchmarks/."""
    stem = path.stem
    if stem.startswith("stability_"):
        script = ROOT / "benchmarks" / "stability" / f"{stem.removeprefix('stability_')}.py"
        if script.exists():
            return f"python {script.relative_to(ROOT)}"
    for candidate in (stem, stem.split("_")[0]):
        script = ROOT / "benchmarks" / f"{candidate}.py"
        if script.exists():
            return f"python {script.relative_to(ROOT)}"
    return ""


def section(title: str, source: str, command: str, body: str) -> str:
    head = f"## {title}\n\nFrom `{source}`" + (f", written by `{command}`" if command else "") + ".\n\n"
    return head + body.rstrip() + "\n"


LABELS = {"bond": "bond", "lps": "LPS", "correspondence": "correspondence"}


def headline(results: dict) -> str:
    """The README's headline rows, from the same files."""
    rows = []
    conv = results.get("convergence.json")
    if conv:
        for dx in (5e-4, 1.25e-4):
            r = {x["model"]: x for x in conv["rows"] if x["study"] == "delta" and abs(x["dx"] - dx) < 1e-12}
            if r:
                rows.append([f"L2 error of u against FEM, Δx = {1e3 * dx:g} mm, m = 3",
                             " / ".join(pct(r[m]["error_l2"], 2) for m in ("bond", "lps", "correspondence") if m in r) + " (bond / LPS / correspondence)"])
        for dx in (1e-3, 5e-4):
            r = {x["model"]: x for x in conv.get("rows_3d", []) if abs(x["dx"] - dx) < 1e-12}
            if r:
                models = [m for m in ("bond", "lps", "correspondence") if m in r]
                rows.append([f"3-D plate (5 mm thick) against the 3-D FEM reference, Δx = {1e3 * dx:g} mm, m = 3",
                             " / ".join(pct(r[m]["error_l2"], 2) for m in models) + f" ({' / '.join(LABELS.get(m, m) for m in models)})"])
    tve = results.get("time_vs_error_quick.json")
    if tve:
        for method, label in (("static", "Jacobi (the default below 20 000 particles)"), ("static-multigrid", '`preconditioner="multigrid"`')):
            for r in tve["gpd"]:
                if r.get("method") == method and abs(r["dx"] - 5e-4) < 1e-12:
                    rows.append([f"static solve of the default plate ({r['particles']} particles), {label}",
                                 f"{r['time_solve_s']:.3g} s ({r['iterations']} iterations) after a {r['time_compile_s']:.2g} s compile; "
                                 f"scikit-fem P1 at the same error: {r['fem_p1_time_at_error_s']:.3g} s"])
    grad = results.get("gradient_check.json")
    if grad:
        rows.append([f"jax.grad against central differences (Δx = {1e3 * grad['dx']:g} mm; " + ", ".join(r["parameter"] for r in grad["rows"]) + ")",
                     f"≤ {grad['max_rel_error']:.1e} relative"])
    for _, d in results.get("calibration", []):
        if d["params"] == ["E", "nu"] and abs(d["dx"] - 5e-4) < 1e-12:
            rows.append([f"calibration of E, ν to the FEM field ({d['model']}, Δx = 0.5 mm)",
                         f"E {100 * (d['fitted']['E'] / d['truth']['E'] - 1):+.2f} %, ν {100 * (d['fitted']['nu'] / d['truth']['nu'] - 1):+.2f} % "
                         f"in {d['steps']} L-BFGS steps"])
    grif = results.get("griffith.json")
    if grif:
        first = {}
        for r in grif["rows"]:
            first.setdefault(r["model"], r)
        if {"bond", "lps"} <= set(first):
            b, s = first["bond"], first["lps"]
            rows.append([f"onset of growth of a centre crack (a = {b['a_over_delta']:g}δ, m = {b['m']:g}) / Griffith's σc with the finite-width correction",
                         f"{b['onset_ratio']:.3f} / {s['onset_ratio']:.3f} (bond / LPS)"])
    frac = results.get("fracture.json")
    if frac:
        for r in frac["rows"]:
            if r.get("running_crack") and r.get("branched"):
                recalled = "" if r.get("material_values_read", True) else " (material values recalled, not read)"
                rows.append([f"{r.get('material', 'soda-lime')} glass plate of Ha & Bobaru (2010){recalled} at {r['stress_Pa'] / 1e6:g} MPa, "
                             f"Δx = {1e3 * r['dx']:g} mm ({r['particles']} particles)",
                             f"fastest tip {r['max_speed']:.0f} m/s = {r['max_speed_over_rayleigh']:.2f} of the Rayleigh speed; "
                             f"first branch {1e3 * r['branch_x']:.1f} mm past the notch"])
    pre3 = results.get("preconditioners_3d.json")
    if pre3:
        its = {}
        for r in pre3["rows"]:
            its.setdefault(r["preconditioner"], {})[r["particles"]] = r["iterations"]
        if {"jacobi", "multigrid"} <= set(its):
            n = sorted(its["multigrid"])
            rows.append([f"3-D static solve, bond-based cubes of {n[0]}–{n[-1]} particles: CG iterations, multigrid / Jacobi",
                         f"{'/'.join(str(its['multigrid'][k]) for k in n)} / {'/'.join(str(its['jacobi'][k]) for k in n)}"])
    stat = results.get("statmech.json")
    if stat:
        errs = [r["error_lattice_gpd"] for r in stat["rows"] if abs(r["dx"] - 5e-4) < 1e-12]
        if errs:
            rows.append([f"coarse-grained {stat['atoms']}-atom spring lattice against the bond-based GPD plate (Δx = 0.5 mm)",
                         f"{pct(min(errs), 2)}–{pct(max(errs), 2)} relative L2 away from the hole and edges"])
    if not rows:
        return ""
    return "## Headline results\n\n" + table(["quantity", "result"], rows)


def scripts() -> str:
    """The benchmark scripts with the first line of each one's docstring."""
    rows = []
    for folder in (ROOT / "benchmarks", ROOT / "benchmarks" / "stability"):
        for path in sorted(folder.glob("*.py")):
            if path.name.startswith("_") or path.stem == "common":
                continue
            doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""
            rows.append([f"`python {path.relative_to(ROOT)}`", " ".join(doc.strip().split("\n\n")[0].split()) if doc.strip() else ""])
    return ("## The scripts\n\nEach prints a table and writes its JSON to `benchmarks/results/`; most take `--quick` for a "
            "small subset and `--help` for their options.\n\n" + table(["command", "what it measures"], rows))


def render() -> str:
    files = sorted(p for p in RESULTS.rglob("*.json"))
    results, unknown = {}, []
    calib = []
    for p in files:
        data = json.loads(p.read_text())
        rel = p.relative_to(RESULTS)
        if rel.parts[0] == "calibration":
            calib.append((p.parent.name, data))
        elif rel.name in KNOWN and len(rel.parts) == 1:
            results[rel.name] = data
        else:
            unknown.append((rel, data))
    if calib:
        results["calibration"] = calib
    out = ["# Benchmarks\n",
           "Generated by `python docs/gen_benchmarks.py` from the JSON files in `benchmarks/results/`; do not edit by hand. "
           "Each section names its file and the command that writes it. Timings come from shared 2-core CPU hosts and vary between "
           "runs and hosts by up to 2–3×; accuracy numbers and iteration counts do not.\n"]
    out.append(headline(results))
    for key in ORDER:
        if key == "calibration" and calib:
            out.append(section("Calibration against the FEM field", "benchmarks/results/calibration/*/calibration.json",
                               "gpd-jax calibrate [--params E,nu,horizon] [--dx ...]", calibration(calib)))
        elif key in results:
            title, command, fmt = KNOWN[key]
            out.append(section(title, f"benchmarks/results/{key}", command, fmt(results[key])))
    out.append(scripts())
    if unknown:
        out.append("## Other results\n\nEvery other file in `benchmarks/results/`, as stored.\n")
        for rel, data in unknown:
            cmd = command_for(RESULTS / rel)
            out.append(f"### `{rel}`\n\n" + (f"Written by `{cmd}`.\n\n" if cmd else "") + generic(data).rstrip() + "\n")
    return "\n".join(out).rstrip() + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if the page is out of date")
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        if not PAGE.exists() or PAGE.read_text() != text:
            print(f"{PAGE.relative_to(ROOT)} is out of date: run python docs/gen_benchmarks.py", file=sys.stderr)
            return 1
        return 0
    PAGE.write_text(text)
    print(f"wrote {PAGE.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

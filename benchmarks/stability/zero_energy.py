"""Zero-energy (hourglass) modes: the correspondence model with and without stabilisation under a
checkerboard perturbation, against the bond-based and LPS models.

    python benchmarks/stability/zero_energy.py [--quick] [--stabilisation 0 0.01 0.1 1] [--steps 4000]

A checkerboard u_i = A (−1)^(p+q) e (grid indices p, q; e = x̂ or ŷ) leaves the correspondence
deformation gradient of Eq. 50 at F = I wherever the neighbourhood is symmetric (Σ_j ω (u_j − u_i)
⊗ ξ_ij V_j = 0, the summand being odd in ξ), so without stabilisation it costs no energy there.
Two scenes, plane stress, E = 1 GPa, ν = 1/3, ρ = 1000 kg/m³, t = 0.01 m, m = δ/Δx = 3:

* "periodic": an n × n square with periodic bonds (minimal-image neighbour list): every
  neighbourhood is complete, so the checkerboard is an exact eigenmode (a Fourier mode at the
  Nyquist wavevector) and the plain correspondence model gives it exactly zero stiffness.
* "bar": a 2 m × 0.5 m bar clamped through a 3Δx layer at x < 0 (all components prescribed),
  free elsewhere; the clamp removes the rigid modes, the free edges stiffen the checkerboard
  locally (their neighbourhoods are not symmetric).

Measured, for Correspondence(stabilisation=G_s) with every G_s, BondBased and StateBased (LPS):

(a) the Rayleigh quotient ω² = uᵀKu / uᵀMu [1/s²] of the checkerboard in x and y and of the
    stripes (−1)^p (K = −V ∂f/∂u from jax.jacfwd of ``gpd_jax.internal_force``, M = ρV lumped),
    its ratio to the bond-based one; from the eigenpairs of M⁻¹K: the lowest ω, the lowest ω of
    a mode whose shape is mostly Nyquist content (||Gv|| / ||v|| > 1/2, G as in (b)) — a
    spurious low-energy mode when far below ω_max — and the lowest mode's own Nyquist fraction;
    the largest ω (2/ω_max is the true Verlet limit) against ``gpd_jax.stable_time_step``.
(b) Verlet (``gpd_jax.solve(scene, "verlet")``, dt = 0.8 × min(stable_time_step, 2/ω_max)) from
    the checkerboard in x (A = 1e-4 m): free, and with the bar pulled by a traction σ = 1 MPa on
    its last column. The checkerboard amplitude a(t) = Σ c_i u_i·x̂ / Σ c_i² (c_i = ±1, free
    particles) is recorded every ``--record`` steps; reported: max |a| / |a(0)| and the growth
    rate γ [1/s], the slope of log(max |a| per window) against time over 10 windows (γ t_end, the
    number of e-foldings over the run, next to it). On the bar: the Nyquist content of the
    loaded response from rest, max_t ||Gu|| / ||u|| (G the filter of :func:`nyquist_filter`:
    gain 1 on the checkerboard and the stripes, O(Δx²) on smooth fields), and a run from a random
    perturbation (normal, 1e-6 m) under the same traction: max_t ||Gu(t)|| / ||Gu(0)||, its growth
    rate and the final ||Gu|| / ||u||.
(c) the static solve (rtol 1e-10) of the bar (i) under the traction, with the clamp layer
    prescribed to the analytic uniaxial field u = σ/E (x, −ν(y − H/2)) (a patch test: the
    continuum solution is exactly that field) and (ii) under a point force (1 kN, −y) on the top
    right corner particle (rigid clamp): converged, iterations, the Nyquist content ||Gu|| / ||u||,
    the relative L2 error against the analytic field (i) or against the LPS solution of the same
    scene (ii), and (ii) the mean tip deflection over a Timoshenko beam's (:func:`beam_tip_deflection`).

Writes benchmarks/results/stability_zero_energy.json.
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import numpy as np

try:  # run as a script (python benchmarks/stability/zero_energy.py) or imported by the tests
    from common import stiffness_and_mass, table, write
except ModuleNotFoundError:
    from benchmarks.stability.common import stiffness_and_mass, table, write

E, NU, RHO, T = 1e9, 1 / 3, 1000.0, 0.01
M_RATIO = 3.0


def material(name: str):
    """A material from a label: "bond", "lps" or "corr:<G_s>"."""
    from gpd_jax import materials as M

    if name == "bond":
        return M.BondBased(E=E, density=RHO, thickness=T)
    if name == "lps":
        return M.StateBased(E=E, nu=NU, density=RHO, thickness=T)
    return M.Correspondence(E=E, nu=NU, density=RHO, thickness=T, stabilisation=float(name.split(":")[1]))


def periodic_bonds(particles, horizon_max: float, box: float):
    """A :class:`~gpd_jax.neighbours.NeighbourList` of the square [0, box)² with periodic
    images: all pairs closer than horizon_max + Δx/2 in the minimal-image distance, ξ the
    minimal-image vector. Needs box > 2 (horizon_max + Δx/2) so that no pair is bonded twice."""
    import jax.numpy as jnp
    from scipy.spatial import cKDTree

    from gpd_jax.neighbours import NeighbourList

    h = particles.spacing
    radius = float(horizon_max + 0.5 * h)
    if box <= 2 * radius:
        raise ValueError(f"box must exceed 2 (horizon_max + spacing/2) = {2 * radius:.6g} m for periodic bonds; got {box}")
    x = np.asarray(particles.x, dtype=np.float64)
    n, d = x.shape
    pairs = cKDTree(x, boxsize=box).query_pairs(radius, output_type="ndarray")
    i = np.concatenate([pairs[:, 0], pairs[:, 1]])
    j = np.concatenate([pairs[:, 1], pairs[:, 0]])
    order = np.lexsort((j, i))
    i, j = i[order], j[order]
    counts = np.bincount(i, minlength=n)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.arange(i.size) - start[i]
    back = slot[np.searchsorted(i * n + j, j * n + i)]
    k = int(counts.max())
    index = np.full((n, k), n, dtype=np.int32)
    reverse = np.zeros((n, k), dtype=np.int32)
    xi = np.zeros((n, k, d))
    xi[..., 0] = radius
    index[i, slot], reverse[i, slot] = j, back
    dx = x[j] - x[i]
    xi[i, slot] = dx - box * np.rint(dx / box)  # minimal image
    dtype = particles.x.dtype
    return NeighbourList(index=jnp.asarray(index), mask=jnp.asarray(index < n), xi=jnp.asarray(xi, dtype),
                         length=jnp.asarray(np.linalg.norm(xi, axis=-1), dtype), reverse_index=jnp.asarray(reverse), radius=radius)


def periodic_square(name: str, n: int, dx: float):
    """The n × n periodic square of spacing dx [m] (no boundary, no loads)."""
    import gpd_jax as gpd

    p = gpd.grid([0.0, 0.0], [n * dx, n * dx], dx, thickness=T)
    return gpd.Scene(p, periodic_bonds(p, M_RATIO * dx, n * dx), material(name), M_RATIO * dx)


def bar(name: str, dx: float, *, length: float = 2.0, height: float = 0.5, load: str | None = None, sigma: float = 1e6,
        point_force: float = 1e3):
    """The clamped bar [0, length] × [0, height] [m] with a clamp layer of ceil(m) Δx at x < 0.

    ``load``: None (clamp u = 0), "tension" (traction σ [Pa] in +x on the last column, clamp
    layer prescribed to the analytic uniaxial field u = σ/E (x, −ν (y − height/2))) or "point"
    (a force ``point_force`` [N] in −y on the top right corner particle, clamp u = 0).
    """
    import gpd_jax as gpd

    layer = np.ceil(M_RATIO) * dx
    p = gpd.grid([-layer, 0.0], [length, height], dx, thickness=T)
    x = np.asarray(p.x)
    clamp = np.flatnonzero(x[:, 0] < 0)
    tip = np.flatnonzero(x[:, 0] > length - dx)
    value, loads = np.zeros(2), []
    if load == "tension":
        value = analytic_tension(x[clamp], sigma, height)
        loads = [gpd.Traction(tip, np.array([sigma, 0.0]), height * T)]
    elif load == "point":
        corner = int(np.argmax(x[:, 0] + x[:, 1]))
        loads = [gpd.Force(np.array([corner]), np.array([0.0, -point_force]))]
    elif load is not None:
        raise ValueError(f"unknown load {load!r}; allowed: None, 'tension', 'point'")
    return gpd.Scene(p, gpd.neighbours.build(p, M_RATIO * dx), material(name), M_RATIO * dx,
                     dirichlet=[gpd.Dirichlet(clamp, value=value)], loads=loads, sets={"clamp": clamp, "tip": tip})


def analytic_tension(x, sigma: float, height: float):
    """Uniaxial stress σ in x of the plane-stress continuum: u = σ/E (x, −ν (y − height/2)) [m]."""
    return sigma / E * np.stack([x[:, 0], -NU * (x[:, 1] - 0.5 * height)], 1)


def beam_tip_deflection(force: float = 1e3, length: float = 2.0, height: float = 0.5) -> float:
    """Tip deflection [m] of a Timoshenko cantilever of the bar's section under an end force [N]:
    F L³/(3 E I) + F L/(κ G A), I = t H³/12, A = t H, κ = 5/6, G = E/(2(1 + ν))."""
    inertia, area, shear = T * height**3 / 12, T * height, E / (2 * (1 + NU))
    return force * length**3 / (3 * E * inertia) + force * length / (5 / 6 * shear * area)


def checkerboard(scene):
    """c_i = (−1)^(p+q) from the grid indices (p, q) of every particle."""
    x = np.asarray(scene.particles.x, dtype=np.float64)
    pq = np.rint((x - x.min(0)) / scene.particles.spacing).astype(int)
    return 1.0 - 2.0 * (pq.sum(1) % 2)


def nyquist_filter(scene):
    """The sparse (N, N) filter G = I − (I − H_x)(I − H_y) that passes every mode at the grid's
    Nyquist wavenumber in x, in y or both (stripes and the checkerboard, all zero-energy modes of
    the plain correspondence model) with gain 1 and smooth fields at O(Δx²): H_a is the 3-point
    high-pass [−1 2 −1]/4 along grid direction a, one-sided [1 −2 1]/4 where a neighbour is missing
    (same gains: 1 at the Nyquist wavenumber, Δx² ∂²/4 on smooth fields, 0 on affine ones)."""
    import scipy.sparse as sp

    x = np.asarray(scene.particles.x, dtype=np.float64)
    pq = np.rint((x - x.min(0)) / scene.particles.spacing).astype(int)
    where = {tuple(v): k for k, v in enumerate(pq)}
    n = len(x)
    eye = sp.identity(n, format="csr")
    low = []
    for a in range(2):
        step = np.eye(2, dtype=int)[a]
        rows, cols, vals = [], [], []
        for k, v in enumerate(pq):
            lo, hi = where.get(tuple(v - step)), where.get(tuple(v + step))
            if lo is not None and hi is not None:
                st = [(lo, -0.25), (k, 0.5), (hi, -0.25)]
            elif hi is not None and where.get(tuple(v + 2 * step)) is not None:
                st = [(k, 0.25), (hi, -0.5), (where[tuple(v + 2 * step)], 0.25)]
            elif lo is not None and where.get(tuple(v - 2 * step)) is not None:
                st = [(k, 0.25), (lo, -0.5), (where[tuple(v - 2 * step)], 0.25)]
            else:
                st = []
            for j, w in st:
                rows.append(k)
                cols.append(j)
                vals.append(w)
        low.append(eye - sp.csr_matrix((vals, (rows, cols)), shape=(n, n)))
    return (eye - low[0] @ low[1]).tocsr()


def nyquist_content(u, G) -> float:
    """||G u|| [m] over every particle and both components."""
    return float(np.linalg.norm(G @ np.asarray(u, dtype=np.float64)))


def nyquist_fraction(u, G) -> float:
    """||G u|| / ||u||: 1 for a pure Nyquist mode, O(Δx²) for a smooth field."""
    return nyquist_content(u, G) / float(np.linalg.norm(np.asarray(u)))


def spectrum(scene):
    """(K, M, free, eigenvalues of M⁻¹K sorted by real part, their eigenvectors) on the free components."""
    K, mass, free = stiffness_and_mass(scene)
    lam, vec = np.linalg.eig(K / mass[:, None])
    order = np.argsort(lam.real)
    return K, mass, free, lam[order], vec[:, order]


def rayleigh(K, mass, free, pattern):
    """uᵀKu / uᵀMu [1/s²] of the flat displacement ``pattern`` (N·d,) on the free components."""
    u = pattern[free]
    return float(u @ K @ u / (u @ (mass * u)))


def trajectory(scene, u0, dt: float, steps: int, record: int):
    """(t [s], u at every ``record`` steps (R, N, d)) of a Verlet run from u0 at rest, as one
    compiled scan over ``gpd_jax.solve(scene, "verlet", steps=record)`` calls."""
    import equinox as eqx
    import jax.numpy as jnp

    import gpd_jax as gpd

    @eqx.filter_jit
    def run(scene, u0, dt):
        def chunk(carry, _):
            u, v = carry
            sol = gpd.solve(scene, "verlet", dt=dt, steps=record, u0=u, v0=v, force_dt=True, checks=False)
            return (sol.u, sol.v), sol.u

        _, us = jax.lax.scan(chunk, (u0, jnp.zeros_like(u0)), None, length=steps // record)
        return jnp.concatenate([scene.constrain(u0)[None], us])

    us = np.asarray(run(scene, jnp.asarray(u0), jnp.asarray(dt)))
    return dt * record * np.arange(us.shape[0]), us


def growth(t, amp, windows: int = 10):
    """(max |amp| / |amp(0)|, γ [1/s]): γ the least-squares slope of log(max |amp| per window)."""
    amp = np.abs(np.asarray(amp))
    ratio = float(amp.max() / amp[0])
    k = len(t) // windows
    env = np.array([amp[i * k:(i + 1) * k].max() for i in range(windows)])
    tc = np.array([t[i * k:(i + 1) * k].mean() for i in range(windows)])
    if not np.all(np.isfinite(env)) or np.any(env <= 0):
        return ratio, float("nan")
    return ratio, float(np.polyfit(tc, np.log(env), 1)[0])


def patterns(scene):
    """Nyquist patterns (N, d): the checkerboard (−1)^(p+q) in x and y and the stripes (−1)^p in x
    and y (all four are zero-energy modes of the plain correspondence model on a full grid)."""
    x = np.asarray(scene.particles.x, dtype=np.float64)
    pq = np.rint((x - x.min(0)) / scene.particles.spacing).astype(int)
    n = len(x)
    out = {}
    for label, sign in (("", 1.0 - 2.0 * (pq.sum(1) % 2)), ("stripe_", 1.0 - 2.0 * (pq[:, 0] % 2))):
        for a, axis in enumerate("xy"):
            u = np.zeros((n, 2))
            u[:, a] = sign
            out[f"{label}{axis}"] = u
    return out


def mode_rows(names, args):
    """(a) and (b): checkerboard stiffness and Verlet runs on the periodic square and the bar."""
    import gpd_jax as gpd

    rows = []
    for name in names:
        for kind in ("periodic", "bar"):
            t0 = time.perf_counter()
            scene = periodic_square(name, args.n_periodic, args.dx) if kind == "periodic" else bar(name, args.dx)
            n, d = scene.fixed.shape
            K, mass, free, lam, vec = spectrum(scene)
            G = nyquist_filter(scene)
            c = checkerboard(scene)
            row = dict(scene=kind, model=name, particles=n)
            for label, pattern in patterns(scene).items():
                row[f"omega2_{label}"] = rayleigh(K, mass, free, pattern.ravel())
            w_max = float(np.sqrt(np.max(np.abs(lam))))
            row["omega_max"] = w_max
            row["dt_stable"] = float(gpd.stable_time_step(scene))
            row["dt_exact"] = 2.0 / w_max
            row["max_imag_over_real"] = float(np.max(np.abs(lam.imag)) / np.max(np.abs(lam.real)))
            # the lowest mode whose shape is mostly Nyquist content (||Gv|| / ||v|| > 1/2): a spurious
            # low-energy mode when its frequency is far below ω_max; the lowest mode's own content
            frac = []
            for k in range(vec.shape[1]):
                v = np.zeros(n * d)
                v[free] = vec[:, k].real
                frac.append(nyquist_fraction(v.reshape(n, d), G) if np.any(v) else 0.0)
            frac = np.asarray(frac)
            omega = np.sqrt(np.maximum(lam.real, 0.0))
            row["omega_nyquist_min"] = float(omega[np.argmax(frac > 0.5)]) if np.any(frac > 0.5) else float("nan")
            row["nyquist_modes_below_omega_max_over_4"] = int(np.sum((frac > 0.5) & (omega < w_max / 4)))
            skip = 2 if kind == "periodic" else 0  # the periodic square's two translations
            row["omega_min"] = float(omega[skip])
            row["lowest_mode_nyquist_fraction"] = float(frac[skip])
            dt = 0.8 * min(row["dt_stable"], row["dt_exact"])
            row["dt"] = dt
            # (b) from the checkerboard (in x), free (and loaded on the bar)
            u0 = np.zeros((n, d))
            u0[:, 0] = args.amplitude * c
            u0[np.asarray(scene.fixed)] = 0.0
            cases = [("free", scene)]
            if kind == "bar":
                cases.append(("tension", bar(name, args.dx, load="tension")))
            for label, sc in cases:
                t, us = trajectory(sc, u0, dt, args.steps, args.record)
                fr = ~np.asarray(sc.fixed)[:, 0]
                amp = us[:, fr, 0] @ c[fr] / (c[fr] @ c[fr])
                ratio, gamma = growth(t, amp)
                row[f"{label}_amp_ratio"] = ratio
                row[f"{label}_growth_rate"] = gamma
                row[f"{label}_efolds"] = gamma * t[-1]
                row[f"{label}_finite"] = bool(np.all(np.isfinite(us)))
            row["t_end"] = float(t[-1])
            if kind == "bar":
                sc = bar(name, args.dx, load="tension")
                # the load alone, from rest: the Nyquist content of the dynamic response
                _, us = trajectory(sc, np.asarray(sc.prescribed), dt, args.steps, args.record)
                row["load_nyquist_fraction_max"] = float(max(nyquist_fraction(u, G) for u in us[1:]))
                # a random perturbation under the traction: growth of its Nyquist content
                rng = np.random.default_rng(0)
                u0 = np.where(np.asarray(sc.fixed), np.asarray(sc.prescribed), args.noise * rng.normal(size=(n, d)))
                t, us = trajectory(sc, u0, dt, args.steps, args.record)
                hc = np.array([nyquist_content(u, G) for u in us])
                ratio, gamma = growth(t, hc)
                row["random_nyquist_ratio"] = ratio
                row["random_growth_rate"] = gamma
                row["random_final_nyquist_fraction"] = nyquist_fraction(us[-1], G)
            row["wall_s"] = time.perf_counter() - t0
            rows.append(row)
            print({k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in row.items()}, file=sys.stderr)
    bond = {r["scene"]: r for r in rows if r["model"] == "bond"}
    for r in rows:
        if r["scene"] in bond:
            r["omega2_x_over_bond"] = r["omega2_x"] / bond[r["scene"]]["omega2_x"]
    return rows


def static_rows(names, args):
    """(c): static solves of the bar under tension (patch test) and a point force."""
    import gpd_jax as gpd

    rows = []
    reference = {}
    for name in ["lps"] + [nm for nm in names if nm != "lps"]:
        for load in ("tension", "point"):
            scene = bar(name, args.dx, load=load)
            G = nyquist_filter(scene)
            t0 = time.perf_counter()
            row = dict(load=load, model=name)
            try:
                sol = gpd.solve(scene, "static", rtol=1e-10, max_steps=20_000)
            except (FloatingPointError, ValueError) as err:
                rows.append(row | dict(outcome=f"{type(err).__name__}: {str(err)[:120]}"))
                continue
            u = np.asarray(sol.u)
            x = np.asarray(scene.particles.x)
            free = ~np.asarray(scene.fixed)[:, 0]
            if load == "tension":
                exact = analytic_tension(x, 1e6, 0.5)
                err = np.linalg.norm((u - exact)[free]) / np.linalg.norm(exact[free])
            else:
                if name == "lps":
                    reference[load] = u
                err = np.linalg.norm((u - reference[load])[free]) / np.linalg.norm(reference[load][free])
            if load == "point":  # tip deflection against the Timoshenko cantilever F L³/(3EI) + F L/(κ G A)
                tip = np.asarray(scene.sets["tip"])
                row["tip_over_beam"] = float(-u[tip, 1].mean() / beam_tip_deflection())
            row |= dict(converged=bool(sol.converged), iterations=int(sol.iterations), residual=float(sol.residual),
                        nyquist_fraction=nyquist_fraction(u, G),
                        error=float(err), error_against="analytic" if load == "tension" else "lps",
                        wall_s=time.perf_counter() - t0)
            rows.append(row)
            print(row, file=sys.stderr)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="a small version (Δx = 0.125 m, 12 × 12 periodic square, 600 steps)")
    ap.add_argument("--stabilisation", type=float, nargs="+", default=[0.0, 0.01, 0.1, 1.0], help="G_s values of Correspondence")
    ap.add_argument("--dx", type=float, default=None, help="grid spacing [m] (default 0.0625, quick 0.125)")
    ap.add_argument("--n-periodic", type=int, default=None, help="side of the periodic square in particles (default 16, quick 12)")
    ap.add_argument("--steps", type=int, default=None, help="Verlet steps per run (default 4000, quick 600)")
    ap.add_argument("--record", type=int, default=10, help="steps between recorded states")
    ap.add_argument("--amplitude", type=float, default=1e-4, help="checkerboard amplitude A [m]")
    ap.add_argument("--noise", type=float, default=1e-6, help="standard deviation of the random perturbation [m]")
    ap.add_argument("--out", default="stability_zero_energy", help="name of the JSON file in benchmarks/results/")
    args = ap.parse_args(argv)
    args.dx = args.dx or (0.125 if args.quick else 0.0625)
    args.n_periodic = args.n_periodic or (12 if args.quick else 16)
    args.steps = args.steps or (600 if args.quick else 4000)
    jax.config.update("jax_enable_x64", True)
    names = [f"corr:{g:g}" for g in args.stabilisation] + ["bond", "lps"]
    t0 = time.perf_counter()
    modes = mode_rows(names, args)
    statics = static_rows(names, args)
    cols_a = ["scene", "model", "omega2_x", "omega2_y", "omega2_stripe_y", "omega2_x_over_bond", "omega_min", "omega_nyquist_min",
              "lowest_mode_nyquist_fraction", "omega_max", "dt_stable", "dt_exact"]
    cols_b = ["scene", "model", "free_amp_ratio", "free_growth_rate", "free_efolds", "tension_amp_ratio", "tension_growth_rate",
              "load_nyquist_fraction_max", "random_nyquist_ratio", "random_growth_rate", "random_final_nyquist_fraction", "t_end"]
    cols_c = ["load", "model", "converged", "iterations", "residual", "nyquist_fraction", "error", "error_against", "tip_over_beam", "outcome"]
    print("\n(a) checkerboard stiffness ω² = uᵀKu/uᵀMu [1/s²] and spectrum\n")
    print(table(modes, cols_a))
    print("\n(b) Verlet runs: checkerboard amplitude max|a|/|a0| and growth rate γ [1/s]\n")
    print(table(modes, cols_b))
    print("\n(c) static solves of the bar\n")
    print(table(statics, cols_c))
    wall = time.perf_counter() - t0
    print(f"\n(total {wall:.0f} s on a shared 2-core machine, compile included)")
    path = write(args.out, dict(args=vars(args), modes=modes, static=statics, wall_s=wall))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

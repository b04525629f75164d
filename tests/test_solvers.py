"""The three solvers against each other and against independent truths."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gpd_jax as gpd
from gpd_jax import materials as M
from gpd_jax.equations import State, density_rate, rhs


@pytest.fixture(scope="module")
def plate():
    return gpd.scenes.plate_with_hole(dx=1e-3, m=3.0)


@pytest.fixture(scope="module")
def static_solution(plate):
    return gpd.solve(plate, "static", rtol=1e-12)


def rel(a, b):
    return float(jnp.linalg.norm(a - b) / jnp.linalg.norm(b))


def test_static_solution_is_in_equilibrium(plate, static_solution):
    sol = static_solution
    assert bool(sol.converged) and float(sol.residual) < 1e-10
    # the top row's load is balanced: mean top displacement is that of a plate of this stiffness
    assert 2.5e-5 < float(sol.u[plate.sets["top"], 1].mean()) < 2.9e-5
    # ghosts mirror their sources
    ghosts = np.asarray(plate.sets["clamp"])
    np.testing.assert_array_equal(sol.u[ghosts], -sol.u[plate.ghost_source[ghosts]])


def test_relaxation_agrees_with_static(plate, static_solution):
    sol = gpd.solve(plate, "relaxation", rtol=1e-10)
    print(f"\nrelaxation: {int(sol.iterations)} steps; static: {int(static_solution.iterations)} Krylov iterations")
    assert bool(sol.converged)
    assert rel(sol.u, static_solution.u) < 1e-6


@pytest.mark.parametrize("krylov", [pytest.param("gmres", marks=pytest.mark.slow), "bicgstab"])
def test_krylov_methods_agree(plate, static_solution, krylov):
    assert rel(gpd.solve(plate, "static", krylov=krylov, rtol=1e-12).u, static_solution.u) < 1e-9


@pytest.mark.slow
def test_rigid_clamp_uses_cg_and_is_symmetric():
    scene = gpd.scenes.plate_with_hole(dx=1e-3, clamp="rigid")
    sol = gpd.solve(scene, "static", rtol=1e-10)
    assert bool(sol.converged)
    # CG's operator must be symmetric: check w·A v = v·A w for random v, w
    free = ~scene.fixed
    vol = scene.particles.volume[:, None]
    A = lambda v: jnp.where(free, -vol * gpd.internal_force(jnp.where(free, v, 0.0), scene), 0.0)
    rng = np.random.default_rng(0)
    v, w = (jnp.asarray(rng.normal(size=scene.fixed.shape)) for _ in range(2))
    assert float(jnp.sum(w * A(v))) == pytest.approx(float(jnp.sum(v * A(w))), rel=1e-12)


def test_relaxation_not_converged_is_reported(plate):
    with pytest.warns(RuntimeWarning, match=r"the relaxation solve stopped after \d+ iterations .* without reaching rtol"):
        sol = gpd.solve(plate, "relaxation", rtol=1e-12, max_steps=200, chunk=100)
    assert not bool(sol.converged) and float(sol.residual) > 1e-12 and int(sol.iterations) >= 200


def _vibration_scene(n=6, length=4.0):
    """A cantilever of height 0.5 and ``length`` with n particles across."""
    return gpd.scenes.cantilever(length, 0.5, 0.5 / n)


@pytest.mark.slow
def test_verlet_free_vibration_energy_and_period():
    scene = _vibration_scene()
    n, d = scene.fixed.shape
    free = np.flatnonzero(~np.asarray(scene.fixed).ravel())
    vol = np.repeat(np.asarray(scene.particles.volume), d)
    # stiffness and mass of the free components, and the lowest mode (independent of the integrator)
    jac = jax.jacfwd(lambda u: gpd.internal_force(u.reshape(n, d), scene).ravel())(jnp.zeros(n * d))
    K = -(np.asarray(jac) * vol[:, None])[np.ix_(free, free)]
    mass = 1000.0 * vol[free]
    evals, evecs = np.linalg.eigh(K / np.sqrt(mass[:, None] * mass[None]))
    omega = np.sqrt(evals[0])
    mode = np.zeros(n * d)
    mode[free] = 1e-4 * evecs[:, 0] / np.sqrt(mass) / np.abs(evecs[:, 0] / np.sqrt(mass)).max()
    dt = 0.8 * float(gpd.stable_time_step(scene))
    steps = 10_000
    sol = gpd.solve(scene, "verlet", steps=steps, dt=dt, u0=jnp.asarray(mode.reshape(n, d)), record_energy=True)
    energy = np.asarray(sol.history["kinetic"] + sol.history["strain"])
    e0 = 0.5 * mode[free] @ K @ mode[free]
    drift = np.abs(energy / e0 - 1).max()
    first, last = energy[:1000].mean(), energy[-1000:].mean()
    # period from the crossings of the strain energy's mean: it oscillates at twice the mode's
    # frequency, so consecutive crossings are a quarter period apart
    strain = np.asarray(sol.history["strain"])
    crossings = np.flatnonzero(np.diff(np.sign(strain - strain.mean())) != 0)
    period = 4 * (crossings[-1] - crossings[0]) / (len(crossings) - 1) * dt
    expected = 2 * np.pi / omega
    print(f"\nω dt = {omega * dt:.3e}, {len(crossings)} crossings; Verlet at 0.8 dt_c: max |E/E0 − 1| = {drift:.2e}, mean first/last 1000 steps rel. diff {abs(last / first - 1):.2e}, "
          f"period {period:.6e} s vs {expected:.6e} s from the static stiffness")
    assert drift < 1e-3
    assert abs(last / first - 1) < 1e-6
    assert period == pytest.approx(expected, rel=0.01)


def test_verlet_time_step_above_stable_is_refused_and_blowup_reported():
    scene = _vibration_scene(4, 1.0)
    dt_c = float(gpd.stable_time_step(scene))
    with pytest.raises(ValueError, match="dt = .* exceeds the stable time step"):
        gpd.solve(scene, "verlet", steps=10, dt=1.5 * dt_c)
    u0 = 1e-6 * jnp.sin(7 * scene.particles.x)
    with pytest.raises(FloatingPointError, match=r"blew up at step \d+: particle \d+ at x = \["):
        gpd.solve(scene, "verlet", steps=20_000, dt=3.0 * dt_c, force_dt=True, u0=u0)


def test_continuity_conserves_mass_and_is_exact_for_uniform_expansion():
    p = gpd.grid([0, 0], [1, 1], 1 / 16, thickness=0.01)
    nl = gpd.neighbours.build(p, 3 / 16)
    scene = gpd.Scene(p, nl, M.StateBased(E=1e9, nu=0.3, density=1000.0, thickness=0.01), 3 / 16, continuity=True)
    rng = np.random.default_rng(0)
    v = jnp.asarray(rng.normal(size=(p.n, 2)))
    rho = jnp.asarray(1000 + rng.normal(size=p.n))
    mass_rate = float(jnp.sum(p.volume * density_rate(v, rho, scene)))
    scale = float(jnp.sum(jnp.abs(p.volume * density_rate(v, rho, scene))))
    assert abs(mass_rate) < 1e-12 * scale
    alpha = 0.01
    x = np.asarray(p.x)
    inner = np.all((x > 3 / 16 + 1 / 16) & (x < 1 - 3 / 16 - 1 / 16), axis=1)
    rate = density_rate(alpha * p.x, jnp.full(p.n, 1000.0), scene)
    np.testing.assert_allclose(rate[inner], -1000.0 * 2 * alpha, rtol=1e-12)
    # and rhs() carries it when the scene switches it on
    out = rhs(State(jnp.zeros((p.n, 2)), alpha * p.x, jnp.full(p.n, 1000.0)), scene)
    np.testing.assert_allclose(out.rho, rate)


def test_solve_bad_input(plate):
    with pytest.raises(ValueError, match="unknown method 'implicit'"):
        gpd.solve(plate, "implicit")
    with pytest.raises(ValueError, match="unknown krylov 'minres'"):
        gpd.solve(plate, "static", krylov="minres")
    with pytest.raises(ValueError, match="steps must be a positive integer"):
        gpd.solve(plate, "verlet")
    with pytest.raises(ValueError, match="dt must be finite and > 0"):
        gpd.solve(plate, "verlet", steps=3, dt=-1.0)
    with pytest.raises(TypeError, match="scene must be a gpd_jax.Scene"):
        gpd.solve("plate", "static")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(dirichlet=[gpd.Dirichlet(np.array([], int))]), r"dirichlet\[0\].indices must not be empty"),
        (dict(dirichlet=[gpd.Dirichlet(np.array([10_000]))]), r"dirichlet\[0\].indices must hold indices in \[0, "),
        (dict(loads=[gpd.BodyForce(np.array([0]), np.array([np.nan, 0.0]))]), r"loads\[0\].density must be finite"),
        (dict(loads=[gpd.Traction(np.array([0]), np.array([0.0, np.inf]), 1.0)]), r"loads\[0\].traction must be finite"),
        (dict(loads=[gpd.Traction(np.array([0]), np.array([0.0, 1.0]), 0.0)]), r"loads\[0\].area must be finite and > 0"),
        (dict(loads=[gpd.BodyForce(np.array([0]), np.array([1.0, 0.0, 0.0]))]), r"loads\[0\] must be a vector of shape \(2,\)"),
        (dict(dirichlet=[gpd.Dirichlet(np.array([0]))], loads=[gpd.BodyForce(np.array([0]), np.array([1.0, 0.0]))]),
         "loads act on prescribed displacement components"),
        (dict(horizon=1e-4), "horizon must be >= the particle spacing"),
        (dict(horizon=0.2), "horizon must be <= the neighbour list's horizon_max"),
        (dict(horizon=-1.0), "horizon must be finite and > 0"),
    ],
)
def test_scene_bad_input(kwargs, match):
    p = gpd.grid([0, 0], [0.1, 0.1], 0.01, thickness=1e-3)
    nl = gpd.neighbours.build(p, 0.03)
    horizon = kwargs.pop("horizon", 0.03)
    with pytest.raises(ValueError, match=match):
        gpd.Scene(p, nl, M.BondBased(E=1e9, thickness=1e-3), horizon, **kwargs)


def test_scene_float_leaves_can_be_swapped_without_retracing(plate):
    stiffer = eqx.tree_at(lambda s: s.material.E, plate, 2 * plate.material.E)
    a = gpd.solve(plate, "static", rtol=1e-12).u
    b = gpd.solve(stiffer, "static", rtol=1e-12).u
    assert rel(2 * b, a) < 1e-9  # linear elasticity: twice E, half the displacement

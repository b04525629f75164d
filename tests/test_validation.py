"""The catalogue of bad inputs: each case builds or solves something invalid and must raise the
stated exception, quickly, with a message that names the parameter and says what was received
or what is allowed. None may hang or return NaN."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import gpd_jax as gpd
from gpd_jax import materials as M

DX = 0.1


def _particles(d=2, n=(8, 4)):
    upper = [DX * k for k in n[:d]] if d > 1 else [DX * n[0]]
    return gpd.grid([0.0] * d, upper, DX, thickness=0.01 if d == 2 else None)


def _scene(material=None, horizon=3 * DX, **kwargs):
    p = kwargs.pop("particles", None) or _particles()
    nl = gpd.neighbours.build(p, 3 * DX)
    return gpd.Scene(p, nl, material or M.BondBased(E=1e9, density=1000.0, thickness=0.01), horizon, **kwargs)


def _clamped(**kwargs):
    """A small clamped bar (left column fixed) with a body force on the right column."""
    p = _particles()
    x = np.asarray(p.x)
    left, right = np.flatnonzero(x[:, 0] < DX), np.flatnonzero(x[:, 0] > 7 * DX)
    return _scene(particles=p, dirichlet=[gpd.Dirichlet(left)], loads=[gpd.BodyForce(right, np.array([1e6, 0.0]))],
                  **kwargs)


def _with_x(x, volume=None, spacing=DX):
    x = np.asarray(x, float)
    return gpd.Particles(x, np.full(len(x), DX**2) if volume is None else volume, spacing)


def _xy(nan_at=None, value=np.nan):
    x = np.asarray(_particles().x).copy()
    if nan_at is not None:
        x[nan_at] = value
    return x


def _mirror_ghost_on_prescribed():
    p = _particles()
    return _scene(particles=p, dirichlet=[gpd.Dirichlet(np.array([0]))], ghosts=[gpd.Ghost(np.array([1]), np.array([0]))])


def _singular_correspondence():
    # one row of particles in 2-D: every shape tensor K_i = Σ ω ξ⊗ξ V has rank 1
    p = gpd.grid([0.0, 0.0], [1.0, DX], DX, thickness=0.01)
    nl = gpd.neighbours.build(p, 3 * DX)
    scene = gpd.Scene(p, nl, M.Correspondence(E=1e9, nu=0.3, density=1000.0, thickness=0.01), 3 * DX)
    return gpd.solve(scene, "static")


STABLE = None


def _dt_factor(f):
    scene = _clamped()
    dt = float(gpd.stable_time_step(scene)) * f
    return gpd.solve(scene, "verlet", steps=3, dt=dt)


CASES = [
    # materials
    ("E = 0", lambda: M.BondBased(E=0.0), ValueError, r"\bE\b.*> 0.*got 0"),
    ("E < 0", lambda: M.StateBased(E=-1e9, nu=0.3), ValueError, r"\bE\b.*got -1"),
    ("E = nan", lambda: M.Correspondence(E=np.nan, nu=0.3), ValueError, r"\bE\b.*finite.*got nan"),
    ("density = 0", lambda: M.BondBased(E=1e9, density=0.0), ValueError, r"density.*got 0"),
    ("density < 0", lambda: M.StateBased(E=1e9, nu=0.3, density=-5.0), ValueError, r"density.*got -5"),
    ("thickness = 0", lambda: M.BondBased(E=1e9, thickness=0.0), ValueError, r"thickness.*got 0"),
    ("grid thickness < 0", lambda: gpd.grid([0, 0], [1, 1], DX, thickness=-1.0), ValueError, r"thickness.*got -1"),
    ("nu = 0.5 (LPS)", lambda: M.StateBased(E=1e9, nu=0.5), ValueError, r"nu must lie in \(-1.0, 0.5\).*got 0.5"),
    ("nu < -1 (correspondence)", lambda: M.Correspondence(E=1e9, nu=-1.5), ValueError, r"nu must lie.*got -1.5"),
    ("nu != 1/3 (bond, plane stress)", lambda: M.BondBased(E=1e9, nu=0.3), ValueError, r"nu must be 0.333333.*got 0.3"),
    ("nu != 1/4 (bond, 3-D)", lambda: M.BondBased(E=1e9, nu=1 / 3, plane="3d"), ValueError, r"nu must be 0.25.*got 0.333"),
    ("unknown plane", lambda: M.BondBased(E=1e9, plane="plane"), ValueError, r"unknown plane 'plane'; allowed"),
    ("unknown law", lambda: M.Correspondence(E=1e9, nu=0.3, law="neo"), ValueError, r"unknown law 'neo'"),
    ("stabilisation < 0", lambda: M.Correspondence(E=1e9, nu=0.3, stabilisation=-1.0), ValueError, r"stabilisation.*got -1"),
    ("unknown calibration", lambda: M.StateBased(E=1e9, nu=0.3, calibration="none"), ValueError, r"unknown calibration"),
    ("unknown dilatation", lambda: M.StateBased(E=1e9, nu=0.3, dilatation="exact"), ValueError, r"unknown dilatation"),
    ("unknown model", lambda: gpd.scenes.plate_with_hole(1e-3, model="elastic"), ValueError, r"unknown model 'elastic'"),
    # particles and geometry
    ("spacing = 0 (grid)", lambda: gpd.grid([0, 0], [1, 1], 0.0), ValueError, r"spacing.*got 0"),
    ("spacing < 0 (Particles)", lambda: _with_x(_xy(), spacing=-0.1), ValueError, r"spacing.*got -0.1"),
    ("spacing does not divide box", lambda: gpd.grid([0, 0], [1, 1], 0.3), ValueError, r"spacing 0.3 must divide"),
    ("NaN position", lambda: _with_x(_xy(3)), ValueError, r"x must be finite; entry \(3, 0\) is nan"),
    ("inf position", lambda: _with_x(_xy(5, np.inf)), ValueError, r"x must be finite; entry \(5, 0\) is inf"),
    ("NaN volume", lambda: _with_x(_xy(), np.where(np.arange(32) == 2, np.nan, DX**2)), ValueError, r"volume must be finite; entry \(2,\)"),
    ("zero volume", lambda: _with_x(_xy(), np.where(np.arange(32) == 4, 0.0, DX**2)), ValueError, r"volume must be > 0.*particle 4 has volume 0"),
    ("volume shape mismatch", lambda: _with_x(_xy(), np.ones(5)), ValueError, r"volume must have shape \(N,\) = \(32,\).*got \(5,\)"),
    ("x with 4 columns", lambda: _with_x(np.zeros((3, 4))), ValueError, r"x must have shape \(N, d\).*got shape \(3, 4\)"),
    ("x 1-D array", lambda: _with_x(np.zeros(3)), ValueError, r"x must have shape \(N, d\).*got shape \(3,\)"),
    ("empty particle set", lambda: _with_x(np.zeros((0, 2))), ValueError, r"x must hold at least one particle.*N = 0"),
    ("unknown dtype", lambda: gpd.grid([0, 0], [1, 1], DX, dtype="float8"), ValueError, r"dtype must be one of 'float32', 'float64'; got 'float8'"),
    ("integer dtype", lambda: gpd.grid([0, 0], [1, 1], DX, dtype=np.int32), ValueError, r"dtype must be one of .*got .*int32"),
    # neighbour lists
    ("horizon_max = 0", lambda: gpd.neighbours.build(_particles(), 0.0), ValueError, r"horizon_max.*got 0"),
    ("horizon_max < spacing", lambda: gpd.neighbours.build(_particles(), 0.5 * DX), ValueError, r"horizon_max must be >= the particle spacing.*got 0.05"),
    ("horizon_max > body", lambda: gpd.neighbours.build(_particles(), 5.0), ValueError, r"horizon_max must not exceed the body's size.*got 5"),
    ("duplicate particles", lambda: gpd.neighbours.build(_with_x(np.r_[_xy(), _xy()[:1]]), 3 * DX), ValueError, r"particles must be distinct: particles 0 and 32"),
    ("capacity too small", lambda: gpd.neighbours.build(_particles(), 3 * DX, capacity=4), ValueError, r"capacity must be >= the largest neighbourhood \(\d+ bonds\); got 4"),
    ("capacity not an integer", lambda: gpd.neighbours.build(_particles(), 3 * DX, capacity=20.5), TypeError, r"capacity must be an int.*got 20.5"),
    ("isolated particle", lambda: gpd.neighbours.build(_with_x(np.r_[_xy(), [[3.0, 0.05]]]), 3 * DX), ValueError, r"1 particle\(s\) have no neighbour.*32 at"),
    ("margin < 0", lambda: gpd.neighbours.build(_particles(), 3 * DX, margin=-0.1), ValueError, r"margin.*got -0.1"),
    # scenes
    ("horizon = 0", lambda: _scene(horizon=0.0), ValueError, r"horizon must be finite and > 0, got 0"),
    ("horizon < spacing", lambda: _scene(horizon=0.5 * DX), ValueError, r"horizon must be >= the particle spacing.*got 0.05"),
    ("horizon > list's horizon_max", lambda: _scene(horizon=4 * DX), ValueError, r"horizon must be <= the neighbour list's horizon_max.*got 0.4"),
    ("2-D material, 3-D particles", lambda: _scene(particles=_particles(3, (4, 4, 4))), ValueError, r"material plane='plane_stress' needs 2-D particles.*3-D"),
    ("3-D material, 2-D particles", lambda: _scene(M.StateBased(E=1e9, nu=0.3, plane="3d")), ValueError, r"plane='3d' needs 3-D particles"),
    ("unknown kernel", lambda: _scene(kernel="gauss"), ValueError, r"unknown kernel 'gauss'; allowed"),
    ("unknown sph_kernel", lambda: _scene(sph_kernel="quartic"), ValueError, r"unknown kernel 'quartic'"),
    ("Dirichlet index out of range", lambda: _scene(dirichlet=[gpd.Dirichlet(np.array([32]))]), ValueError, r"dirichlet\[0\].indices must hold indices in \[0, 31\].*32"),
    ("Dirichlet negative index", lambda: _scene(dirichlet=[gpd.Dirichlet(np.array([-1]))]), ValueError, r"dirichlet\[0\].indices.*-1"),
    ("Dirichlet float indices", lambda: _scene(dirichlet=[gpd.Dirichlet(np.array([0.5]))]), ValueError, r"dirichlet\[0\].indices must be a 1-D array of particle indices"),
    ("Dirichlet component out of range", lambda: _scene(dirichlet=[gpd.Dirichlet(np.array([0]), components=(2,))]), ValueError, r"dirichlet\[0\].components must lie in \[0, 1\]; got \[2\]"),
    ("Dirichlet NaN value", lambda: _scene(dirichlet=[gpd.Dirichlet(np.array([0]), np.array([np.nan, 0.0]))]), ValueError, r"dirichlet\[0\].value must be finite"),
    ("Dirichlet value shape", lambda: _scene(dirichlet=[gpd.Dirichlet(np.array([0, 1]), np.zeros(3))]), ValueError, r"dirichlet\[0\].value must broadcast to \(2, 2\).*got shape \(3,\)"),
    ("load on prescribed component", lambda: _scene(dirichlet=[gpd.Dirichlet(np.array([0]))], loads=[gpd.BodyForce(np.array([0]), np.array([1.0, 0.0]))]), ValueError, r"loads act on prescribed displacement components.*particle 0"),
    ("load index out of range", lambda: _scene(loads=[gpd.BodyForce(np.array([99]), np.array([1.0, 0.0]))]), ValueError, r"loads\[0\].indices must hold indices in \[0, 31\]"),
    ("NaN body force", lambda: _scene(loads=[gpd.BodyForce(np.array([1]), np.array([np.nan, 0.0]))]), ValueError, r"loads\[0\].density must be finite"),
    ("inf traction", lambda: _scene(loads=[gpd.Traction(np.array([1]), np.array([np.inf, 0.0]), 1.0)]), ValueError, r"loads\[0\].traction must be finite"),
    ("load of wrong dimension", lambda: _scene(loads=[gpd.BodyForce(np.array([1]), np.ones(3))]), ValueError, r"loads\[0\] must be a vector of shape \(2,\); got shape \(3,\)"),
    ("load of wrong type", lambda: _scene(loads=[np.ones(2)]), TypeError, r"loads\[0\] must be a BodyForce, a Traction or a Force; got ndarray"),
    ("ghost source prescribed", _mirror_ghost_on_prescribed, ValueError, r"ghosts\[0\].sources must be free particles"),
    ("singular shape tensor", _singular_correspondence, ValueError, r"shape tensor K_i is singular or ill-conditioned.*particle"),
    # solve
    ("scene not a Scene", lambda: gpd.solve("plate"), TypeError, r"scene must be a gpd_jax.Scene; got str"),
    ("unknown method", lambda: gpd.solve(_clamped(), "implicit"), ValueError, r"unknown method 'implicit'; allowed"),
    ("unknown krylov", lambda: gpd.solve(_clamped(), krylov="minres"), ValueError, r"unknown krylov 'minres'; allowed"),
    ("misspelt solver option", lambda: gpd.solve(_clamped(), rtl=1e-6), TypeError, r"unknown option 'rtl' for method='static'; allowed"),
    ("zero Verlet checkpoints", lambda: gpd.solve(_clamped(), "verlet", steps=10, checkpoints=0), ValueError, r"checkpoints must be"),
    ("option of another method", lambda: gpd.solve(_clamped(), "relaxation", krylov="cg"), TypeError, r"unknown option 'krylov' for method='relaxation'"),
    ("rtol = 0", lambda: gpd.solve(_clamped(), rtol=0.0), ValueError, r"rtol must be finite and > 0, got 0"),
    ("max_steps = 0", lambda: gpd.solve(_clamped(), "relaxation", max_steps=0), ValueError, r"max_steps must be a positive integer; got 0"),
    ("chunk = 0", lambda: gpd.solve(_clamped(), "relaxation", chunk=0), ValueError, r"chunk must be a positive integer; got 0"),
    ("steps missing", lambda: gpd.solve(_clamped(), "verlet"), ValueError, r"steps must be a positive integer for method='verlet'; got None"),
    ("steps = 0", lambda: gpd.solve(_clamped(), "verlet", steps=0), ValueError, r"steps must be a positive integer.*got 0"),
    ("dt = 0", lambda: gpd.solve(_clamped(), "verlet", steps=3, dt=0.0), ValueError, r"dt must be finite and > 0, got 0"),
    ("dt < 0", lambda: gpd.solve(_clamped(), "verlet", steps=3, dt=-1e-6), ValueError, r"dt must be finite and > 0, got -1e-06"),
    ("dt = nan", lambda: gpd.solve(_clamped(), "verlet", steps=3, dt=np.nan), ValueError, r"dt must be finite"),
    ("dt above the stable step", lambda: _dt_factor(1.01), ValueError, r"dt = .* exceeds the stable time step"),
    ("unknown stable-step estimate", lambda: gpd.solve(_clamped(), "verlet", steps=3, stable_step="exact"), ValueError, r"stable_step.*'exact'"),
    ("stable_time_step: unknown estimate", lambda: gpd.stable_time_step(_clamped(), estimate="eig"), ValueError, r"estimate must be one of \('bound', 'spectral'\); got 'eig'"),
    ("safety <= 0", lambda: gpd.solve(_clamped(), "verlet", steps=3, safety=0.0), ValueError, r"safety must be finite and > 0, got 0"),
    ("NaN initial velocity", lambda: gpd.solve(_clamped(), "verlet", steps=3, v0=jnp.full((32, 2), jnp.nan)), ValueError, r"v0 must be finite; entry \(\d+, 0\) is nan"),
    ("inf initial displacement", lambda: gpd.solve(_clamped(), "verlet", steps=3, u0=jnp.full((32, 2), jnp.inf)), ValueError, r"u0 must be finite"),
    ("v0 of wrong shape", lambda: gpd.solve(_clamped(), "verlet", steps=3, v0=jnp.zeros((32, 3))), ValueError, r"v0 must have shape \(32, 2\); got \(32, 3\)"),
    ("rho0 <= 0", lambda: gpd.solve(_clamped(), "verlet", steps=3, rho0=jnp.zeros(32)), ValueError, r"rho0 must be > 0"),
    # operators
    ("operator: unknown kernel", lambda: gpd.influence("box", gpd.neighbours.build(_particles(), 3 * DX), 0.3), ValueError, r"unknown kernel 'box'"),
    ("operator: horizon < 0", lambda: gpd.influence("constant", gpd.neighbours.build(_particles(), 3 * DX), -0.3), ValueError, r"horizon.*got -0.3"),
    ("operator: u of wrong shape", lambda: gpd.deformation_gradient(jnp.zeros((32, 3)), jnp.ones((32, 1)), gpd.neighbours.build(_particles(), 3 * DX), jnp.ones(32)), ValueError, r"influence must live on bonds|u must have shape"),
]


@pytest.mark.parametrize(("build", "error", "pattern"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_refused_with_a_clear_message(build, error, pattern):
    with pytest.raises(error) as info:
        out = build()
        # never reached when the check works; but never let NaN through silently either
        leaves = [x for x in jax.tree.leaves(out) if isinstance(x, jax.Array)]
        assert all(bool(jnp.all(jnp.isfinite(x))) for x in leaves if jnp.issubdtype(x.dtype, jnp.floating))
    msg = str(info.value)
    assert re.search(pattern, msg), f"message {msg!r} does not match {pattern!r}"


def test_catalogue_is_large_enough():
    assert len(CASES) >= 30
    assert len({c[0] for c in CASES}) == len(CASES)


# --- property-based: random invalid scalars are refused, random valid ones accepted -----------


@settings(max_examples=40, deadline=None)
@given(st.one_of(st.floats(max_value=0.0), st.just(float("nan")), st.just(float("inf")), st.just(float("-inf"))))
def test_non_positive_or_non_finite_moduli_are_refused(value):
    for name in ("E", "density", "thickness"):
        kwargs = dict(E=1e9, nu=0.3) | {name: value}
        with pytest.raises(ValueError, match=rf"{name} must be finite and > 0, got"):
            M.StateBased(**kwargs)


@settings(max_examples=40, deadline=None)
@given(st.floats(allow_nan=True, allow_infinity=True))
def test_poisson_ratio_range_of_lps(nu):
    ok = np.isfinite(nu) and -1.0 < nu < 0.5
    if ok:
        assert float(M.StateBased(E=1e9, nu=nu).nu) == pytest.approx(nu)
    else:
        with pytest.raises(ValueError, match=r"nu must lie in \(-1.0, 0.5\), got"):
            M.StateBased(E=1e9, nu=nu)

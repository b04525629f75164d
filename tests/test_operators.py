"""The identities of the seed paper's §2.2, §2.3 and §3.3, checked numerically in float64."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gpd_jax as gpd
from gpd_jax import geometry, kernels, neighbours
from gpd_jax import operators as op


def jittered_cloud(n=16, jitter=0.25, seed=0):
    """A 2-D cloud on [0, 1]^2: cell centres moved randomly by up to ``jitter`` spacings."""
    h = 1.0 / n
    p = geometry.grid([0, 0], [1, 1], h)
    rng = np.random.default_rng(seed)
    x = np.asarray(p.x) + rng.uniform(-jitter * h, jitter * h, p.x.shape)
    vol = p.volume * rng.uniform(0.8, 1.2, p.n)
    return gpd.Particles(x, vol, h)


@pytest.fixture(scope="module")
def cloud():
    p = jittered_cloud()
    delta = 3.0 * p.spacing
    return p, neighbours.build(p, delta), delta


def rel(a, b):
    return abs(a - b) / max(abs(a), abs(b))


def test_nonlocal_gauss_theorem(cloud):
    # Ω: points farther than δ from the box's edge; Ω_I: the layer around it (Eq. 25/32).
    p, nl, delta = cloud
    x = np.asarray(p.x)
    inner = np.all((x > delta) & (x < 1 - delta), axis=1)
    omega = -op.kernel_gradient("wendland_c2", nl, delta, dim=2)
    rng = np.random.default_rng(1)
    for _ in range(3):
        G = jnp.asarray(rng.normal(size=nl.xi.shape))
        D = op.nonlocal_divergence(G, omega, nl, p.volume)
        N = op.interaction(G, omega, nl, p.volume)
        lhs = float(jnp.sum((D * p.volume)[inner]))
        rhs = float(jnp.sum((N * p.volume)[~inner]))
        scale = float(jnp.sum(jnp.abs(D * p.volume)[inner]))
        assert abs(lhs - rhs) <= 1e-12 * scale
        assert abs(lhs) > 1e-6 * scale  # the flux is not trivially zero


def test_adjointness(cloud):
    p, nl, delta = cloud
    omega = -op.kernel_gradient("cubic_spline", nl, delta, dim=2)
    rng = np.random.default_rng(2)
    vj = nl.neighbour(p.volume)
    for _ in range(3):
        u = jnp.asarray(rng.normal(size=p.n))
        G = jnp.asarray(rng.normal(size=nl.xi.shape))
        lhs = float(jnp.sum(p.volume * u * op.nonlocal_divergence(G, omega, nl, p.volume)))
        star = op.nonlocal_adjoint(u, omega, nl)
        rhs = float(jnp.sum(p.volume[:, None] * vj * jnp.sum(star * G, axis=-1)))
        assert rel(lhs, rhs) <= 1e-12
    # the tensor (row-wise) form for vector u
    u = jnp.asarray(rng.normal(size=(p.n, 2)))
    G = jnp.asarray(rng.normal(size=nl.xi.shape[:2] + (2, 2)))
    lhs = float(jnp.sum(p.volume[:, None] * u * op.nonlocal_divergence(G, omega, nl, p.volume)))
    rhs = float(jnp.sum(p.volume[:, None, None, None] * vj[..., None, None] * op.nonlocal_adjoint(u, omega, nl) * G))
    assert rel(lhs, rhs) <= 1e-12


def _local_limit_error(eps, ratio=12.5):
    """|D(G)(x0) − ∇·G(x,x)| at the particle nearest x0 for ω_loc = −∇_y W_gauss(y − x, ε).

    The Gaussian is cut at four widths (its kink there is ~1e-7 of the peak, below the O(ε²)
    error), and ε/Δx is not an integer, so no lattice point sits exactly on the cut-off.
    """
    h = eps / ratio
    x0 = np.array([0.3, 0.2])
    p = geometry.grid(x0 - 20 * h, x0 + 20 * h, h)
    nl = neighbours.build(p, eps, margin=0.0)
    omega = -op.kernel_gradient(kernels.Gaussian(width=0.25), nl, eps, dim=2)

    def G(x, y):
        return jnp.stack([jnp.sin(x[..., 0] + 2 * y[..., 1]), jnp.cos(x[..., 1]) * y[..., 0] ** 2 + x[..., 0] * y[..., 1]], -1)

    xi = p.x[:, None] * jnp.ones_like(nl.xi)
    Gb = G(xi, xi + nl.xi)
    D = op.nonlocal_divergence(Gb, omega, nl, p.volume)
    i = int(jnp.argmin(jnp.linalg.norm(p.x - x0, axis=1)))
    xc = p.x[i]
    exact = jnp.trace(jax.jacfwd(lambda z: G(z, z))(xc))
    # the gradient counterpart: Σ_j (f_j − f_i) ω_loc V_j -> ∇f
    f = lambda z: jnp.exp(z[..., 0]) * jnp.cos(3 * z[..., 1])
    grad = op.nonlocal_gradient(f(p.x), omega, nl, p.volume)[i]
    return abs(float(D[i] - exact)), float(jnp.linalg.norm(grad - jax.grad(f)(xc)))


def test_local_limit_order():
    eps = [0.4, 0.2, 0.1, 0.05]
    err = np.array([_local_limit_error(e) for e in eps])
    orders = np.log(err[:-1] / err[1:]) / np.log(2.0)
    print("\nlocal limit (Eq. 33), ε/Δx = 12.5: ε, |D(G) − ∇·G| (order), |G(f) − ∇f| (order)")
    for k, e in enumerate(eps):
        o = ("", "") if k == 0 else tuple(f"({v:.2f})" for v in orders[k - 1])
        print(f"  {e:6.3f}  {err[k, 0]:.3e} {o[0]:7s} {err[k, 1]:.3e} {o[1]}")
    assert np.all(err[-1] < err[0] / 30)
    assert orders.min() >= 1.8


@pytest.mark.parametrize("jitter", [0.0, 0.25])
def test_affine_fields_are_exact(jitter):
    p = jittered_cloud(n=12, jitter=jitter, seed=3)
    delta = 3.0 * p.spacing
    nl = neighbours.build(p, delta)
    H = jnp.array([[0.3, -0.7], [1.1, 0.2]])
    u = p.x @ H.T + jnp.array([0.5, -2.0])
    eye = jnp.eye(2) + H
    w = op.influence("conical", nl, delta, spacing=p.spacing)
    F_pd = op.deformation_gradient(u, w, nl, p.volume)
    g = op.kernel_gradient("cubic_spline", nl, delta, dim=2)
    F_sph = op.sph_deformation_gradient(u, g, nl, p.volume)
    np.testing.assert_allclose(F_pd, jnp.broadcast_to(eye, F_pd.shape), atol=1e-12, rtol=0)
    np.testing.assert_allclose(F_sph, jnp.broadcast_to(eye, F_sph.shape), atol=1e-12, rtol=0)


def test_pd_equals_sph_deformation_gradient(cloud):
    # Eq. 64: with ω⟨ξ⟩ = −W'(r)/r (so that |∇W|/|ξ| = ω), F_PD = F_SPH for any u.
    p, nl, delta = cloud
    g = op.kernel_gradient("wendland_c2", nl, delta, dim=2)
    w = -jnp.sum(g * nl.xi, axis=-1) / nl.length**2
    assert float(jnp.min(jnp.where(nl.mask, w, 1.0))) >= 0
    u = jnp.asarray(np.random.default_rng(4).normal(size=(p.n, 2)))
    F_pd = op.deformation_gradient(u, w, nl, p.volume)
    F_sph = op.sph_deformation_gradient(u, g, nl, p.volume)
    np.testing.assert_allclose(F_pd, F_sph, rtol=1e-12, atol=1e-12 * float(jnp.max(jnp.abs(F_pd))))
    K = op.shape_tensor(w, nl, p.volume)
    np.testing.assert_allclose(K, -op.sph_correction(g, nl, p.volume), rtol=0, atol=1e-12 * float(jnp.max(K)))


def test_shape_tensor_spd_everywhere(cloud):
    p, nl, delta = cloud
    K = op.shape_tensor(op.influence("constant", nl, delta, spacing=p.spacing), nl, p.volume)
    np.testing.assert_allclose(K, jnp.swapaxes(K, 1, 2), rtol=0, atol=1e-15 * float(jnp.max(K)))
    assert float(jnp.min(jnp.linalg.eigvalsh(K))) > 0


@pytest.mark.parametrize("name", ["constant", "conical"])
def test_shape_tensor_matches_analytic_integral(name):
    # interior of a regular grid: K = I π ∫_0^δ ω(r) r^3 dr (2-D); the error falls with m = δ/Δx
    exact = {"constant": np.pi / 4, "conical": np.pi / 20}[name]  # × δ^4
    errs = []
    for m in (3, 6, 12):
        delta = 0.25
        p = geometry.grid([-0.5, -0.5], [0.5, 0.5], delta / m)
        nl = neighbours.build(p, delta)
        K = op.shape_tensor(op.influence(name, nl, delta, spacing=p.spacing), nl, p.volume)
        i = int(jnp.argmin(jnp.linalg.norm(p.x, axis=1)))
        errs.append(float(jnp.max(jnp.abs(K[i] - exact * delta**4 * jnp.eye(2)))) / (exact * delta**4))
    print(f"\nshape tensor ({name}) relative error at m = 3, 6, 12: {errs}")
    assert errs[-1] < 0.01 and errs[-1] < errs[0]


def test_padding_invariance_and_finite_gradients(cloud):
    p, nl, delta = cloud
    padded = neighbours.build(p, delta, capacity=nl.capacity + 7)
    rng = np.random.default_rng(5)
    u = jnp.asarray(rng.normal(size=(p.n, 2)))

    def quantities(bonds, u, horizon):
        w = op.influence("constant", bonds, horizon, spacing=p.spacing)
        omega = -op.kernel_gradient("cubic_spline", bonds, horizon, dim=2)
        F = op.deformation_gradient(u, w, bonds, p.volume)
        D = op.nonlocal_divergence(op.nonlocal_adjoint(u, omega, bonds), omega, bonds, p.volume)
        return F, D

    for a, b in zip(quantities(nl, u, delta), quantities(padded, u, delta)):
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13 * float(jnp.max(jnp.abs(a))))

    def loss(u, horizon):
        F, D = quantities(padded, u, horizon)
        return jnp.sum(F**2) + jnp.sum(D**2)

    gu, gh = jax.grad(loss, argnums=(0, 1))(u, jnp.asarray(0.9 * delta))
    assert bool(jnp.all(jnp.isfinite(gu))) and bool(jnp.isfinite(gh))
    assert float(jnp.max(jnp.abs(gu))) > 0 and float(gh) != 0


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda p, nl: op.deformation_gradient(jnp.zeros((p.n + 1, 2)), jnp.zeros(nl.mask.shape), nl, p.volume), "u must be a point function"),
        (lambda p, nl: op.deformation_gradient(jnp.zeros((p.n, 3)), jnp.zeros(nl.mask.shape), nl, p.volume), r"u must have shape \(N, 2\)"),
        (lambda p, nl: op.shape_tensor(jnp.zeros((p.n, 3)), nl, p.volume), "influence must live on bonds"),
        (lambda p, nl: op.shape_tensor(jnp.zeros(nl.mask.shape), nl, p.volume[:-1]), "volume must be a point function"),
        (lambda p, nl: op.nonlocal_divergence(jnp.zeros((3, 3, 2)), nl.xi, nl, p.volume), "G must live on bonds"),
        (lambda p, nl: op.nonlocal_adjoint(jnp.zeros(p.n), nl.xi[..., :1, :1], nl), "omega must live on bonds"),
        (lambda p, nl: op.influence("constant", nl, 0.0), "horizon must be finite and > 0"),
        (lambda p, nl: op.influence("constant", nl, 0.1, spacing=-1.0), "spacing must be finite and > 0"),
        (lambda p, nl: op.influence("triangle", nl, 0.1), "unknown kernel 'triangle'"),
        (lambda p, nl: op.kernel_gradient("gaussian", nl, -1.0), "horizon must be finite and > 0"),
    ],
)
def test_bad_operator_input(cloud, call, match):
    p, nl, _ = cloud
    with pytest.raises(ValueError, match=match):
        call(p, nl)

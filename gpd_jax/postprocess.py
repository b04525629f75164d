"""Derived fields: nonlocal strain and stress at the particles, the fields of a state for ParaView,
the stress recovered at a hole's edge, and the crack tips of a damage field."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.csgraph
from jaxtyping import Array, Float
from scipy.spatial import cKDTree

from . import operators
from .materials import elasticity_tensor
from .scene import Scene


def strain(u, scene: Scene) -> Float[Array, "N d d"]:
    """Small strain ε = sym(F) − I with F the PD deformation gradient of Eq. 50 (the scene's
    influence function, partial volumes included)."""
    F = operators.deformation_gradient(u, scene.influence(), scene.bonds, scene.volume)
    return 0.5 * (F + jnp.swapaxes(F, -1, -2)) - jnp.eye(scene.dim)


def stress(u, scene: Scene) -> Float[Array, "N d d"]:
    """Cauchy stress σ = C : ε [Pa] of the material's effective continuum (plane stress,
    plane strain or 3-D), from the nonlocal strain of :func:`strain`."""
    m = scene.material
    C = elasticity_tensor(m.E, m.nu, m.plane, scene.dim)
    return jnp.einsum("abcd,ncd->nab", C, strain(u, scene))


def solution_fields(scene: Scene, solution, *, u_fem=None) -> dict[str, np.ndarray]:
    """The fields of one state for ParaView (:func:`gpd_jax.io.write_vtu`,
    :func:`gpd_jax.io.write_xdmf_series`): displacement ``u`` [m], velocity ``v`` [m/s], density
    ``rho`` [kg/m^3] (when evolved), nonlocal ``strain`` [-] and ``stress`` [Pa] (:func:`strain`,
    :func:`stress`), ``damage`` [-] (when the solution holds it) and, given the FEM displacement
    ``u_fem`` (N, d) [m], ``u_fem`` and ``error`` = u − u_fem [m]."""
    u = np.asarray(solution.u)
    fields = {"u": u, "v": np.asarray(solution.v), "strain": np.asarray(strain(solution.u, scene)),
              "stress": np.asarray(stress(solution.u, scene))}
    if solution.rho is not None:
        fields["rho"] = np.asarray(solution.rho)
    if solution.damage is not None:
        fields["damage"] = np.asarray(solution.damage)
    if u_fem is not None:
        fields["u_fem"] = np.asarray(u_fem, float)
        fields["error"] = u - fields["u_fem"]
    return fields


def nearest(scene: Scene, points, among=None) -> np.ndarray:
    """Index of the particle nearest to each point (optionally only ``among`` an index set)."""
    x = np.asarray(scene.particles.x)
    candidates = np.arange(len(x)) if among is None else np.asarray(among)
    d = np.linalg.norm(x[candidates][None] - np.asarray(points, float)[:, None], axis=-1)
    return candidates[np.argmin(d, axis=1)]


def _airy_basis(order: int) -> list[tuple[int, int, int]]:
    """(n, k, p) of the Airy stress functions ρ^k cos(nθ − pπ/2), p = 0 (cos) or 1 (sin), of
    Michell's solution with single-valued displacements and no net force or moment on the hole
    (Barber, *Elasticity*, §8.3): ln ρ (written k = 0, n = 0) and ρ²; ρ³ and ρ⁻¹ for n = 1; the
    four powers n, n + 2, −n, 2 − n for each n = 2 … ``order``."""
    basis = [(0, 0, 0), (0, 2, 0)] + [(1, k, p) for p in (0, 1) for k in (3, -1)]
    return basis + [(n, k, p) for n in range(2, order + 1) for p in (0, 1) for k in (n, n + 2, -n, 2 - n)]


def _airy_polar_stress(basis, rho, theta) -> np.ndarray:
    """σ_rr, σ_θθ, σ_rθ (3, points, terms) of each Airy function at (ρ, θ), ρ = r/R.

    From σ_rr = φ_r/r + φ_θθ/r², σ_θθ = φ_rr, σ_rθ = −(φ_θ/r)_r with φ = ρ^k cos ψ, ψ = nθ − pπ/2:
    ((k − n²) cos ψ, k(k − 1) cos ψ, n(k − 1) sin ψ) · ρ^{k−2}; φ = ln ρ: (1, −1, 0)/ρ²."""
    out = np.zeros((3, rho.size, len(basis)))
    for j, (n, k, p) in enumerate(basis):
        r, psi = rho ** (k - 2.0), n * theta - p * np.pi / 2
        out[:, :, j] = (r, -r, 0 * r) if (n, k) == (0, 0) else ((k - n * n) * r * np.cos(psi), k * (k - 1) * r * np.cos(psi), n * (k - 1) * r * np.sin(psi))
    return out


def hole_edge_samples(order: int = 8) -> int:
    """The fewest stress samples :func:`hole_edge_stress` fits at ``order``: one per Airy function."""
    return len(_airy_basis(order))


def hole_edge_stress(x, sigma, radius, *, order=8):
    """Stress recovered up to a traction-free circular hole from stress samples around it.

    Fits Michell's Airy series about the hole's centre at the origin (:func:`_airy_basis`, up to
    cos and sin of ``order``·θ), constrained to zero traction on r = ``radius``, to the samples
    ``sigma`` (n, 2, 2) [Pa] at ``x`` (n, 2) [m] by least squares, and returns a function of
    points (p, 2) giving the fitted stress (p, 2, 2) [Pa]. Used for the stress concentration at
    the edge (:func:`gpd_jax.study.run_plate`), where the nonlocal strain of the particles within
    one horizon of the edge is not the local field: sample the annulus outside that layer. The
    series holds every plane elastic field around the hole, so the recovery's only errors are the
    truncation at ``order`` and the samples' own error.
    """
    x, sigma = np.asarray(x, float), np.asarray(sigma, float)
    if x.ndim != 2 or x.shape[1] != 2 or sigma.shape != (len(x), 2, 2):
        raise ValueError(f"x must be (n, 2) and sigma (n, 2, 2); got {x.shape} and {sigma.shape}")
    if not radius > 0:
        raise ValueError(f"radius must be > 0 [m], got {radius}")
    if np.any(np.hypot(x[:, 0], x[:, 1]) < radius):
        raise ValueError(f"x: every sample must lie outside the hole (r ≥ radius = {radius} m)")
    basis = _airy_basis(order)
    if len(x) < len(basis):
        raise ValueError(f"x: need at least {len(basis)} samples for order={order}, got {len(x)}")
    # zero traction on ρ = 1, for each harmonic (n, p) separately: Σ (k − n²) c = 0, Σ n(k − 1) c = 0
    harmonic = [(n, p) for n, _, p in basis]
    radial = np.array([1.0 if (n, k) == (0, 0) else k - n * n for n, k, _ in basis])
    shear = np.array([n * (k - 1.0) for n, k, _ in basis])
    rows = [np.where([h == g for h in harmonic], c, 0.0) for g in dict.fromkeys(harmonic) for c in (radial, shear)]
    null = scipy.linalg.null_space(np.array(rows))

    def cartesian(points):
        r, theta = np.hypot(points[:, 0], points[:, 1]), np.arctan2(points[:, 1], points[:, 0])
        srr, stt, srt = _airy_polar_stress(basis, r / radius, theta)
        c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
        return (srr * c * c + stt * s * s - 2 * srt * s * c, srr * s * s + stt * c * c + 2 * srt * s * c,
                (srr - stt) * s * c + srt * (c * c - s * s))

    A = np.concatenate(cartesian(x)) @ null
    b = np.concatenate([sigma[:, 0, 0], sigma[:, 1, 1], sigma[:, 0, 1]])
    coeffs = null @ np.linalg.lstsq(A, b, rcond=None)[0]

    def fitted(points):
        sxx, syy, sxy = (t @ coeffs for t in cartesian(np.atleast_2d(np.asarray(points, float))))
        return np.stack([np.stack([sxx, sxy], -1), np.stack([sxy, syy], -1)], -2)

    return fitted


class CrackTips(NamedTuple):
    """The crack tips of a damage field (:func:`crack_tips`).

    Attributes:
        tips: tip positions (n, d) [m], farthest first.
        length: the crack's length from the origin to each tip along the cracked particles (n,) [m].
        paths: for each tip, the indices of the particles on the shortest path through the
            cracked particles from the origin to the tip.
        forks: (n, n, d) [m]: where the paths to tips a and b part (a branching point), NaN
            for a = b and for tips of cracks that do not meet.
        cracked: the indices of the cracked particles (damage >= threshold).
    """

    tips: np.ndarray
    length: np.ndarray
    paths: list
    forks: np.ndarray
    cracked: np.ndarray


def _distance_to(points, origin):
    """Distance of each of ``points`` (n, d) to ``origin``: a point (d,) or a segment (2, d)."""
    origin = np.asarray(origin, float)
    if origin.ndim == 1:
        return np.linalg.norm(points - origin, axis=1)
    a, b = origin
    t = np.clip((points - a) @ (b - a) / max(float((b - a) @ (b - a)), np.finfo(float).tiny), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * (b - a)), axis=1)


def patch_trace(patch, axis: int, level: float) -> np.ndarray | None:
    """Where a crack's parallelogram crosses a plane: the segment (2, 3) [m] of the
    parallelogram ``patch`` = (corner, edge_a, edge_b) (3, 3) [m] (the points of
    :func:`gpd_jax.damage.precrack`) in the plane x[axis] = ``level`` [m] (``axis`` 0, 1 or 2);
    its two ends coincide where the parallelogram only touches the plane at a corner; None
    where it does not reach the plane. :func:`crack_tips` of 3-D particles measures from the
    trace in its section (:func:`section_layer`)."""
    c, a, b = np.asarray(patch, float)
    corners = [c, c + a, c + a + b, c + b]
    points = []
    for p, q in zip(corners, corners[1:] + corners[:1]):
        dp, dq = p[axis] - level, q[axis] - level
        if dp == 0.0 and dq == 0.0:  # the edge lies in the plane
            points += [p, q]
        elif dp * dq <= 0.0 and dp != dq:
            points.append(p + (q - p) * dp / (dp - dq))
    if len(points) < 2:
        return None
    points = np.unique(np.round(np.asarray(points), 15), axis=0)
    if len(points) == 1:
        return np.stack([points[0], points[0]])
    span = points[:, None, :] - points[None, :, :]
    i, j = np.unravel_index(np.argmax(np.einsum("ijk,ijk->ij", span, span)), span.shape[:2])
    return np.stack([points[i], points[j]])


def section_layer(x, axis: int | None = None, plane: float | None = None, *,
                  name: str = "section_layer") -> tuple[np.ndarray, int, float]:
    """The layer of particles of a 3-D cloud ``x`` (N, 3) [m] nearest the plane
    ``x[axis] = plane`` [m], the section in which :func:`crack_tips` finds the tips of 3-D
    particles: (the indices of the layer's particles, the axis, the layer's coordinate along
    ``axis`` [m]).
    ``axis`` defaults to the axis of least extent (a plate's thickness), ``plane`` to the middle
    of the body along it; of two layers equally near, the lower. ``name``: the function named in
    the error messages. Raises ValueError when ``axis`` is not 0, 1 or 2 or ``plane`` lies
    outside the body."""
    extent = np.ptp(x, axis=0)
    if axis is None:
        axis = int(np.argmin(extent))
    elif not (isinstance(axis, (int, np.integer)) and 0 <= axis < 3):
        raise ValueError(f"{name}: axis must be 0, 1 or 2 (the axis normal to the section of 3-D particles); got {axis!r}")
    axis = int(axis)
    lo, hi = float(x[:, axis].min()), float(x[:, axis].max())
    plane = 0.5 * (lo + hi) if plane is None else plane
    if not (np.isfinite(plane) and lo <= plane <= hi):
        raise ValueError(f"{name}: plane must lie within the body along axis {axis}, [{lo}, {hi}] [m]; got {plane!r}")
    levels = np.unique(x[:, axis])
    gap = np.abs(levels - plane)
    level = float(levels[gap <= gap.min() + 1e-9 * max(hi - lo, np.finfo(float).tiny)][0])  # ties: the lower
    return np.flatnonzero(x[:, axis] == level), axis, level


def crack_tips(x, damage, origin, *, threshold: float = 0.35, spacing: float | None = None,
               separation: float | None = None, axis: int | None = None, plane: float | None = None) -> CrackTips:
    """The crack tips of a damage field, measured from the crack's origin (a notch).

    The cracked particles are those with damage φ >= ``threshold``. The default, 0.35, puts
    the two rows of particles beside a straight crack into its band and no more: a point at
    distance z from a crack loses the fraction (θ − sin θ)/(2π), θ = 2 arccos(z/δ), of its
    bonds (constant influence), 0.42 for the first row at m = δ/Δx = 4 (z = δ/8) and 0.27
    for the second (z = 3δ/8).

    The cracked particles are linked into a graph (neighbours within 1.5 ``spacing``: the 8
    neighbours on a square grid; edge weights their distances). The crack's length at a
    particle is its shortest-path distance through the graph from ``origin`` (a point (d,), or
    a segment (2, d) such as the notch): the paths start at the cracked particles within
    1.5 ``spacing`` of the origin, each with its distance to it, or, in a cracked region not
    connected to those, at its particle nearest the origin. A tip is a particle at which the
    length is largest among the cracked particles within ``separation`` of it (default
    4 ``spacing``; a side branch shorter than that is not a tip of its own) and that is not
    such a start; its position is the mean of the crack's front there: of the cracked
    particles within ``separation`` that lie farthest (within ½ ``spacing``) in the crack's
    direction (their principal axis, pointing from the path's point ``separation`` back to
    the tip), since the crack is several particles wide.

    Where the paths to two tips a and b part (``forks[a, b]``) is the junction of the tree
    they span with the origin: the cracked particle at which the sum of the shortest-path
    distances to the origin, to a and to b is least (the mean of those within ½ ``spacing``
    of the least sum). That is where the band of cracked particles splits in two: for
    branches of half-width w that part at an angle 2θ, w/tan θ along their bisector past the
    meeting point of their centre lines.

    In 3-D a crack is a surface and its tip a front, a curve: the tips are those of the crack's
    trace in a section, the layer of particles nearest the plane x[``axis``] = ``plane`` (by
    default the middle of the body across its axis of least extent: the mid-plane of a plate,
    across which a through crack runs), found as above from the in-plane coordinates of that
    layer. ``origin`` may then also be a pre-crack's parallelogram (3, 3) (corner, edge_a,
    edge_b, as :func:`gpd_jax.damage.precrack` takes it), whose trace in the section is the
    segment the crack grows from.

    Args:
        x: particle positions (N, d) [m], d = 2 or 3.
        damage: per-particle damage (N,) [-] (``Solution.damage`` or a snapshot of it).
        origin: the point (d,) or segment (2, d) [m] the crack grows from; in 3-D also a
            parallelogram (3, 3) [m].
        threshold: the damage that makes a particle cracked, in (0, 1].
        spacing: the particle spacing [m] (default the median distance to the nearest neighbour).
        separation: the least distance [m] between two tips, > 0.
        axis: 3-D only: the axis (0, 1 or 2) normal to the section; default the axis along
            which the body is thinnest.
        plane: 3-D only: the section's coordinate along ``axis`` [m], within the body; default
            the middle of the body along it. The layer of particles nearest it is used (the lower
            of two equally near: a plate of an even number of layers).

    Returns:
        :class:`CrackTips`, the tips sorted by decreasing length (none when nothing is cracked
        beyond the origin). In 3-D the tips and forks are 3-D points of the section's layer,
        and ``paths`` and ``cracked`` index ``x`` (the cracked particles of that layer).
    """
    x = np.asarray(x, float)
    phi = np.asarray(damage, float)
    if x.ndim != 2 or x.shape[1] not in (2, 3) or phi.shape != (len(x),):
        raise ValueError(f"x must be (N, d) with d = 2 or 3 and damage (N,); got {x.shape} and {phi.shape}")
    origin = np.asarray(origin, float)
    d = x.shape[1]
    shapes = ((d,), (2, d)) + (((3, 3),) if d == 3 else ())
    if origin.shape not in shapes:
        extra = " or a parallelogram (3, 3)" if d == 3 else ""
        raise ValueError(f"origin must be a point ({d},) or a segment (2, {d}){extra} [m]; got shape {origin.shape}")
    if d == 2 and (axis is not None or plane is not None):
        raise ValueError("axis and plane choose the section of 3-D particles; x is 2-D")
    if d == 3:
        return _tips_in_section(x, phi, origin, threshold=threshold, spacing=spacing, separation=separation, axis=axis,
                                plane=plane)
    if not 0 < threshold <= 1:
        raise ValueError(f"threshold must lie in (0, 1]; got {threshold!r}")
    if spacing is None:
        spacing = float(np.median(cKDTree(x).query(x, k=2)[0][:, 1])) if len(x) > 1 else 1.0
    if not (np.isfinite(spacing) and spacing > 0):
        raise ValueError(f"spacing must be finite and > 0 [m]; got {spacing!r}")
    separation = 4.0 * spacing if separation is None else separation
    if not (np.isfinite(separation) and separation > 0):
        raise ValueError(f"separation must be finite and > 0 [m]; got {separation!r}")
    cracked = np.flatnonzero(phi >= threshold)
    empty = CrackTips(np.zeros((0, d)), np.zeros(0), [], np.zeros((0, 0, d)), cracked)
    if cracked.size == 0:
        return empty
    p = x[cracked]
    tree = cKDTree(p)
    link = 1.5 * spacing
    graph = tree.sparse_distance_matrix(tree, link, output_type="coo_matrix").tocsr()
    n_parts, part = scipy.sparse.csgraph.connected_components(graph, directed=False)
    near = _distance_to(p, origin)
    sources = near <= link
    for c in range(n_parts):
        members = part == c
        if not np.any(sources & members):
            sources[np.flatnonzero(members)[np.argmin(near[members])]] = True
    # the origin as one more node, linked to each source by the source's distance to it
    m = len(p)
    start = scipy.sparse.coo_matrix((np.maximum(near[sources], np.finfo(float).tiny), (np.full(sources.sum(), m),
                                     np.flatnonzero(sources))), shape=(m + 1, m + 1))
    rooted = (scipy.sparse.block_diag([graph, scipy.sparse.csr_matrix((1, 1))]) + start).tocsr()
    dist, pred = scipy.sparse.csgraph.dijkstra(rooted, directed=False, indices=m, return_predecessors=True)
    dist, pred = dist[:m], pred[:m]
    neighbours = tree.query_ball_point(p, separation)
    peak = np.array([not sources[i] and dist[i] >= np.max(dist[nb]) for i, nb in enumerate(neighbours)])
    tips, lengths, paths, taken = [], [], [], []
    for i in sorted(np.flatnonzero(peak), key=lambda i: -dist[i]):
        if any(np.linalg.norm(p[i] - p[j]) < separation for j in taken):
            continue
        taken.append(i)
        path = [i]
        while pred[path[-1]] != m:
            path.append(pred[path[-1]])
        path = np.asarray(path[::-1])
        back = path[dist[path] <= dist[i] - separation]
        local = p[neighbours[i]]
        direction = np.linalg.eigh(np.cov(local.T))[1][:, -1] if len(local) > d else p[i] - p[path[0]]
        if direction @ (p[i] - p[back[-1] if back.size else path[0]]) < 0:
            direction = -direction
        ahead = (local - p[i]) @ direction
        front = np.asarray(neighbours[i])[ahead >= np.max(ahead) - 0.5 * spacing]
        tips.append(p[front].mean(axis=0))
        lengths.append(dist[i])
        paths.append(cracked[path])
    if not tips:
        return empty
    forks = np.full((len(tips), len(tips), d), np.nan)
    if len(tips) > 1:
        from_tip = scipy.sparse.csgraph.dijkstra(graph, directed=False, indices=np.asarray(taken))
        for a in range(len(tips)):
            for b in range(a + 1, len(tips)):
                total = dist + from_tip[a] + from_tip[b]
                if np.isfinite(from_tip[a][taken[b]]):
                    least = total <= np.min(total) + 0.5 * spacing
                    forks[a, b] = forks[b, a] = p[least].mean(axis=0)
    return CrackTips(np.asarray(tips), np.asarray(lengths), paths, forks, cracked)


def _tips_in_section(x, phi, origin, *, threshold, spacing, separation, axis, plane) -> CrackTips:
    """:func:`crack_tips` of 3-D particles: the 2-D tips of the section's layer, put back in 3-D."""
    if spacing is None:
        spacing = float(np.median(cKDTree(x).query(x, k=2)[0][:, 1])) if len(x) > 1 else 1.0
    layer, axis, level = section_layer(x, axis, plane, name="crack_tips")
    if origin.shape == (3, 3):
        trace = patch_trace(origin, axis, level)
        if trace is None:
            raise ValueError(f"crack_tips: the origin's parallelogram does not cross the section x[{axis}] = {level} [m]")
        origin = trace
    keep = [a for a in range(3) if a != axis]
    flat = crack_tips(x[layer][:, keep], phi[layer], origin[..., keep], threshold=threshold, spacing=spacing,
                      separation=separation)

    def lift(points):
        out = np.full(points.shape[:-1] + (3,), level)
        out[..., keep] = points
        return np.where(np.isnan(points).any(-1, keepdims=True), np.nan, out)

    return CrackTips(lift(flat.tips), flat.length, [layer[p] for p in flat.paths], lift(flat.forks), layer[flat.cracked])

"""Crack tips of synthetic damage fields whose tips and forks are known exactly: a straight crack
grown from a notch, a symmetric Y (one branching), two separate cracks, 3-D plates (a through
crack, a front slanted across the thickness, the notch as a pre-crack parallelogram, the tips in
a scene file's result.json), and bad input."""

from types import SimpleNamespace

import numpy as np
import pytest

from gpd_jax import scenefile
from gpd_jax.postprocess import crack_tips

H = 2.5e-4  # spacing [m]


def lattice(nx=40, ny=30):
    """A square grid of spacing H with a particle at the origin: x = i H, y = j H."""
    i, j = np.meshgrid(np.arange(-nx, nx + 1), np.arange(-ny, ny + 1), indexing="ij")
    return H * np.stack([i.ravel(), j.ravel()], 1).astype(float)


def band(x, a, b, half_width):
    """Particles of the rectangle 2 ``half_width`` wide along the segment a-b (square ends)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    t = (x - a) @ (b - a) / ((b - a) @ (b - a))
    off = np.linalg.norm(x - (a + t[:, None] * (b - a)), axis=1)
    return (t >= -1e-9) & (t <= 1 + 1e-9) & (off <= half_width)


NOTCH = np.array([[-40 * H, 0.0], [0.0, 0.0]])


def notched(x):
    """The notch's band of partial damage (0.45 on the three rows along it), as a pre-crack leaves."""
    phi = np.zeros(len(x))
    phi[band(x, *NOTCH, 1.2 * H)] = 0.45
    return phi


def test_straight_crack_has_one_tip_at_its_end():
    x = lattice()
    phi = notched(x)
    phi[band(x, [0, 0], [12 * H, 0], 1.2 * H)] = 0.9  # three rows from the notch tip to x = 12 H
    out = crack_tips(x, phi, NOTCH)
    assert out.tips.shape == (1, 2)
    np.testing.assert_allclose(out.tips[0], [12 * H, 0.0], atol=1e-12 * H)  # the end column's mean
    # measured from the notch tip, not its left end (up to the crack's half-width: the end rows' paths are longer)
    assert 12 * H <= out.length[0] <= 12.5 * H
    path = x[out.paths[0]]
    assert np.all(np.diff(path[:, 0]) > 0) and np.all(np.abs(path[:, 1]) <= H)
    assert np.isnan(out.forks).all()
    # the notch's band alone (every particle of it a start of the paths) has no tip
    assert crack_tips(x, notched(x), NOTCH).tips.shape == (0, 2)


@pytest.mark.parametrize("angle", [30.0, 45.0])
def test_y_crack_has_two_tips_and_forks_where_it_branches(angle):
    x = lattice()
    phi = notched(x)
    fork = np.array([8 * H, 0.0])
    phi[band(x, [0, 0], fork, 1.2 * H)] = 1.0
    arm = 14 * H * np.array([np.cos(np.radians(angle)), np.sin(np.radians(angle))])
    ends = [fork + arm, fork + arm * [1, -1]]
    for end in ends:
        phi[band(x, fork, end, 1.2 * H)] = 1.0
    out = crack_tips(x, phi, NOTCH)
    assert out.tips.shape == (2, 2)
    tips = out.tips[np.argsort(-out.tips[:, 1])]
    for tip, end in zip(tips, ends):
        # the farthest particles of a raster band: within one spacing of the arm's end
        assert np.linalg.norm(tip - end) <= H
    np.testing.assert_allclose(tips[0] * [1, -1], tips[1], atol=1e-12 * H)  # the mirror image
    # the bands of half-width w = 1.2 H part w/tan θ past the centre lines' junction
    split = fork + [1.2 * H / np.tan(np.radians(angle)), 0.0]
    np.testing.assert_allclose(out.forks[0, 1], split, atol=0.5 * H)
    np.testing.assert_allclose(out.forks[0, 1], out.forks[1, 0])
    for path in out.paths:  # each path runs through the fork
        assert np.min(np.linalg.norm(x[path] - fork, axis=1)) <= H


def test_separate_cracks_have_no_fork_and_short_side_branches_no_tip():
    x = lattice()
    phi = notched(x)
    phi[band(x, [0, 0], [10 * H, 0], 1.2 * H)] = 1.0
    phi[band(x, [5 * H, 0], [5 * H, 2.5 * H], 0.6 * H)] = 1.0  # a side spur shorter than the separation
    phi[band(x, [20 * H, 10 * H], [30 * H, 10 * H], 1.2 * H)] = 1.0  # a crack of its own, not reached from the notch
    out = crack_tips(x, phi, NOTCH)
    assert out.tips.shape == (2, 2)
    np.testing.assert_allclose(out.tips[np.argmin(out.tips[:, 1])], [10 * H, 0.0], atol=1e-12 * H)
    # the separate crack is measured from its end nearest the origin, so its tip is its far end
    np.testing.assert_allclose(out.tips[np.argmax(out.tips[:, 1])], [30 * H, 10 * H], atol=1e-12 * H)
    assert np.isnan(out.forks).all()


@pytest.mark.parametrize(("kwargs", "match"), [
    (dict(threshold=0.0), r"threshold must lie in \(0, 1\]"),
    (dict(threshold=1.5), r"threshold must lie in \(0, 1\]"),
    (dict(spacing=-1.0), "spacing must be finite and > 0"),
    (dict(separation=0.0), "separation must be finite and > 0"),
    (dict(origin=np.zeros(3)), r"origin must be a point \(2,\) or a segment \(2, 2\)"),
    (dict(damage=np.zeros(5)), r"x must be \(N, d\) with d = 2 or 3 and damage \(N,\)"),
    (dict(axis=2), "axis and plane choose the section of 3-D particles; x is 2-D"),
])
def test_bad_input(kwargs, match):
    x = lattice(4, 4)
    args = dict(x=x, damage=np.zeros(len(x)), origin=np.zeros(2)) | kwargs
    with pytest.raises(ValueError, match=match):
        crack_tips(**args)


NZ = 5  # layers of the 3-D plate: z = 0, H, ..., 4 H; the mid-plane z = 2 H holds a layer


def plate(nx=40, ny=30, nz=NZ):
    """The 2-D lattice stacked in ``nz`` layers z = k H, and each particle's layer k."""
    flat = lattice(nx, ny)
    k = np.repeat(np.arange(nz), len(flat))
    return np.column_stack([np.tile(flat, (nz, 1)), H * k]), k


def slanted(x, k, front=lambda k: 8 + k):
    """The notch through the thickness and a crack of three rows from the notch tip to x = front(k) H
    in layer k (a front slanted across the thickness)."""
    phi = notched(x[:, :2])
    for layer in np.unique(k):
        on = (k == layer) & band(x[:, :2], [0, 0], [front(layer) * H, 0], 1.2 * H)
        phi[on] = 0.9
    return phi


def test_3d_through_crack_tip_on_the_mid_plane():
    x, k = plate()
    phi = slanted(x, k, front=lambda k: 12)
    out = crack_tips(x, phi, np.column_stack([NOTCH, [2 * H, 2 * H]]))
    assert out.tips.shape == (1, 3)
    np.testing.assert_allclose(out.tips[0], [12 * H, 0.0, 2 * H], atol=1e-12 * H)  # the thinnest axis is z
    assert 12 * H <= out.length[0] <= 12.5 * H
    assert np.all(k[out.paths[0]] == 2) and np.all(k[out.cracked] == 2)  # indices into x, of the mid layer
    # the same tip as the 2-D field of that layer
    flat = crack_tips(x[k == 2, :2], phi[k == 2], NOTCH)
    np.testing.assert_allclose(out.tips[:, :2], flat.tips, atol=1e-12 * H)
    np.testing.assert_allclose(out.length, flat.length)
    # four layers: the mid-plane z = 1.5 H lies between two, and the lower, z = H, is taken
    x4, k4 = plate(20, 8, nz=4)
    four = crack_tips(x4, slanted(x4, k4), np.column_stack([NOTCH, [H, H]]))
    np.testing.assert_allclose(four.tips, [[9 * H, 0.0, H]], atol=1e-12 * H)


def test_3d_slanted_front_gives_each_section_its_tip_and_a_parallelogram_origin_its_trace():
    x, k = plate(24, 8)
    phi = slanted(x, k)
    # the notch as a pre-crack parallelogram through the thickness, in the plane y = 0
    patch = np.array([[-40 * H, 0.0, -0.5 * H], [40 * H, 0.0, 0.0], [0.0, 0.0, NZ * H]])
    for layer in range(NZ):
        off = 0.3 if layer < NZ - 1 else -0.3
        out = crack_tips(x, phi, patch, axis=2, plane=(layer + off) * H)  # the nearest layer is `layer`
        assert out.tips.shape == (1, 3)
        np.testing.assert_allclose(out.tips[0], [(8 + layer) * H, 0.0, layer * H], atol=1e-12 * H)
        segment = crack_tips(x, phi, np.column_stack([NOTCH, [layer * H] * 2]), axis=2, plane=layer * H)
        np.testing.assert_allclose(out.tips, segment.tips, atol=1e-12 * H)
        np.testing.assert_allclose(out.length, segment.length, atol=1e-12 * H)
    # the default section: the mid-plane, layer 2
    np.testing.assert_allclose(crack_tips(x, phi, patch).tips[0], [10 * H, 0.0, 2 * H], atol=1e-12 * H)
    # a section across y (the crack's own plane): the cracked rows of the plane y = 0 end at x = (8 + k) H
    across = crack_tips(x, phi, patch, axis=1, plane=0.0)
    assert across.tips.shape[1] == 3 and np.all(across.tips[:, 1] == 0.0)
    assert np.max(across.tips[:, 0]) == pytest.approx((8 + NZ - 1) * H)


def test_3d_result_json_crack_tips_from_the_scene_files_parallelogram():
    x, k = plate(20, 8)
    times = [1e-6, 2e-6]
    fronts = [lambda k: 4, lambda k: 4 + k]
    frames = [{"damage": slanted(x, k, front=f)} for f in fronts]
    notch = {"corner": [-20 * H, 0.0, -0.5 * H], "edge_a": [20 * H, 0.0, 0.0], "edge_b": [0.0, 0.0, NZ * H]}
    config = {"crack": [{"start": None, "end": None} | notch]}
    scene = SimpleNamespace(particles=SimpleNamespace(x=x, spacing=H), volume=np.ones(len(x)))
    sol = SimpleNamespace(damage=frames[-1]["damage"], history={"time": times})
    c = scenefile._fracture_summary(config, scene, sol, times, frames)["crack"]
    np.testing.assert_allclose(c["tips"][0], [[4 * H, 0.0, 2 * H]], atol=1e-12 * H)
    np.testing.assert_allclose(c["tips"][1], [[6 * H, 0.0, 2 * H]], atol=1e-12 * H)
    assert c["tips_at_end"] == 1
    assert c["speed_m_s"][1] == pytest.approx((c["length_m"][1] - c["length_m"][0]) / 1e-6)
    # a pre-crack that stays below the mid-plane: no tips, said so
    low = {"crack": [notch | {"edge_b": [0.0, 0.0, 1.0 * H]}]}
    out = scenefile._fracture_summary(low, scene, sol, times, frames)
    assert "crack" not in out and "mid-plane" in out["crack_note"]


@pytest.mark.parametrize(("kwargs", "match"), [
    (dict(axis=3), "axis must be 0, 1 or 2"),
    (dict(plane=10 * H), r"plane must lie within the body along axis 2, \[0.0, 0.001\]"),
    (dict(origin=np.zeros((2, 2))), r"origin must be a point \(3,\) or a segment \(2, 3\) or a parallelogram \(3, 3\)"),
    (dict(origin=np.array([[0, 0, 5 * H], [H, 0, 0], [0, H, 0]])), "does not cross the section"),
])
def test_3d_bad_input(kwargs, match):
    x, _ = plate(4, 4)
    args = dict(x=x, damage=np.zeros(len(x)), origin=np.zeros(3)) | kwargs
    with pytest.raises(ValueError, match=match):
        crack_tips(**args)


def test_section_layer_and_patch_trace_on_a_known_geometry():
    from gpd_jax.postprocess import patch_trace, section_layer

    # a 4 x 3 x 5 grid of unit spacing: the thinnest axis is 1 (extent 2), its middle layer y = 1
    x = np.stack(np.meshgrid(np.arange(4.0), np.arange(3.0), np.arange(5.0), indexing="ij"), -1).reshape(-1, 3)
    layer, axis, level = section_layer(x)
    assert (axis, level) == (1, 1.0) and len(layer) == 20 and np.all(x[layer, 1] == 1.0)
    layer, axis, level = section_layer(x, axis=2, plane=1.6)  # the nearest layer, z = 2
    assert (axis, level, len(layer)) == (2, 2.0, 12)
    # a parallelogram from (0, 0, 0) spanned by (2, 0, 0) and (1, 0, 4) cut by z = 2: from (0.5, 0, 2) to (2.5, 0, 2)
    trace = patch_trace([[0, 0, 0], [2, 0, 0], [1, 0, 4]], 2, 2.0)
    np.testing.assert_allclose(sorted(trace.tolist()), [[0.5, 0, 2], [2.5, 0, 2]], atol=1e-15)
    assert patch_trace([[0, 0, 0], [2, 0, 0], [1, 0, 4]], 2, 4.5) is None
    with pytest.raises(ValueError, match=r"section_layer: plane must lie within the body along axis 0, \[0.0, 3.0\]"):
        section_layer(x, axis=0, plane=3.5)

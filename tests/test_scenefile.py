"""Scene files: the schema's errors name the key; the shipped example equals `gpd-jax plate-hole`."""

import json
from pathlib import Path

import meshio
import numpy as np
import pytest

from gpd_jax import cli, fem, scenefile, study

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "plate_with_hole.toml"

#: the 0.1 m × 0.02 m bar on a box that the scene-file tests start from
BAR = """
[geometry]
shape = "box"
lower = [0.0, 0.0]
upper = [0.1, 0.02]
spacing = 0.005
thickness = 0.01
[material]
E = 1e9
"""


def test_example_is_the_printed_default(capsys):
    assert cli.main(["run", "--print-default"]) == 0
    printed = capsys.readouterr().out
    assert printed == EXAMPLE.read_text() == scenefile.DEFAULT
    config = scenefile.load(EXAMPLE)
    assert config["geometry"]["shape"] == "plate_with_hole" and config["material"]["model"] == "bond"


def test_example_equals_plate_hole(tmp_path, capsys):
    """`gpd-jax run examples/plate_with_hole.toml` (at Δx = 1 mm) reproduces study.run_plate,
    the engine of `gpd-jax plate-hole`, to round-off."""
    ref = fem.plate_with_hole_fem()
    plate = study.run_plate(dx=1e-3, fem_reference=ref, split_compile=False)
    assert cli.main(["run", str(EXAMPLE), "--set", "geometry.spacing=1e-3", "--out", str(tmp_path), "--quiet"]) == 0
    q = json.loads((tmp_path / "result.json").read_text())
    assert q["particles"] == plate.quantities["particles"] and q["bonds"] == plate.quantities["bonds"]
    assert q["error_l2"] == pytest.approx(plate.quantities["error_l2"], rel=1e-6)
    mesh = meshio.read(tmp_path / "particles.vtu")
    keep = np.asarray(plate.scene.sets["plate"])
    np.testing.assert_allclose(mesh.point_data["u"][:, :2], np.asarray(plate.solution.u)[keep], rtol=1e-7, atol=1e-16)
    np.testing.assert_allclose(mesh.point_data["u_fem"][:, :2], plate.u_fem[keep], rtol=1e-12)
    assert (tmp_path / "displacement.png").stat().st_size > 10_000


def test_box_scene_with_regions_and_force():
    """A bar on a box: clamp by a half-space, total force on a named box set; the body force
    integrates to the requested force and the clamped particles do not move."""
    text = BAR + """[sets.end]
box = { lower = [0.095, 0.0], upper = [0.1, 0.02] }
[[dirichlet]]
half_space = { point = [0.01, 0.0], normal = [-1.0, 0.0] }
[[load]]
type = "force"
set = "end"
force = [100.0, 0.0]
[solver]
method = "static"
[output]
png = false
"""
    config = scenefile.load(text)
    scene = scenefile.build(config)
    x = np.asarray(scene.particles.x)
    b, V = np.asarray(scene.external_force()), np.asarray(scene.volume)
    np.testing.assert_allclose((V[:, None] * b).sum(axis=0), [100.0, 0.0], rtol=1e-12)
    assert np.all(np.asarray(scene.fixed)[x[:, 0] <= 0.01]) and not np.any(np.asarray(scene.fixed)[x[:, 0] > 0.01])
    end = np.asarray(scene.sets["end"])
    assert np.all(x[end, 0] > 0.095)


BASE = scenefile.DEFAULT


@pytest.mark.parametrize(("edit", "match"), [
    (("spacing = 5e-4", "spacng = 5e-4"), r"unknown key geometry\.spacng; did you mean 'spacing'\?"),
    (("[solver]", "[solvr]"), r"unknown section \[solvr\]; did you mean 'solver'\?"),
    (("E = 200e9", "# no E"), r"missing key material\.E \(required\)"),
    (("nu = 0.3333333333333333", "nu = 0.7"), r"material\.nu must be in \(-1\.0, 0\.5\); got 0\.7"),
    (("spacing = 5e-4", "spacing = -1e-3"), r"geometry\.spacing must be > 0; got -0\.001"),
    (('model = "bond"', 'model = "bonds"'), r"material\.model must be one of .*; got 'bonds'; did you mean 'bond'\?"),
    (('method = "static"', 'method = "verlet"'), r"missing key solver\.steps"),
    (('set = "top"', 'set = "tpo"'), r"load\[0\]\.set names no set: 'tpo'; did you mean 'top'\?"),
    (("m = 3.0", 'm = "three"'), r"horizon\.m must be a number; got 'three'"),
    (("traction = [0.0, 1e8]", "# none"), r"missing key load\[0\]\.traction"),
    (('set = "clamp"\naxis', 'box = { lower = [1.0, 1.0], upper = [2.0, 2.0] }\naxis'), r"mirror\[0\] selects no particle"),
])
def test_schema_errors_name_the_key(edit, match):
    text = BASE.replace(*edit, 1)
    assert text != BASE
    with pytest.raises(ValueError, match=match):
        scenefile.build(scenefile.load(text, ["geometry.spacing=2e-3"] if "spacing = -1e-3" not in text else []))


def test_cli_reports_bad_file(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[geometry]\nshap = "box"\n')
    assert cli.main(["run", str(bad)]) == 2
    assert "unknown key geometry.shap; did you mean 'shape'?" in capsys.readouterr().err
    assert cli.main(["run", str(tmp_path / "missing.toml")]) == 2
    assert "does not exist" in capsys.readouterr().err
    with pytest.raises(ValueError, match="section.key=value"):
        scenefile.load(BASE, ["spacing"])


def test_verlet_series_output(tmp_path):
    """[output] every: a Verlet run in segments writes series.xdmf whose last frame is the final state."""
    from gpd_jax import io

    text = BAR + """density = 1000.0
[[dirichlet]]
half_space = { point = [0.01, 0.0], normal = [-1.0, 0.0] }
[[load]]
type = "force"
box = { lower = [0.095, 0.0], upper = [0.1, 0.02] }
force = [100.0, 0.0]
[solver]
method = "verlet"
steps = 20
[output]
every = 10
png = false
"""
    result = scenefile.run(scenefile.load(text), out=tmp_path, progress=False, log=lambda *a: None)
    assert result.summary["iterations"] == 10  # the last segment's steps
    _, times, frames = io.read_xdmf_series(tmp_path / "series.xdmf")
    assert len(frames) == 2 and np.all(np.diff(times) > 0)
    assert times[-1] / times[0] == pytest.approx(2.0)
    np.testing.assert_allclose(frames[-1]["u"][:, :2], np.asarray(result.solution.u), rtol=1e-12)
    assert np.abs(frames[-1]["u"]).max() > np.abs(frames[0]["u"]).max() > 0

"""Scene files: a whole problem in TOML, validated, turned into a :class:`~gpd_jax.Scene`.

``gpd-jax run scene.toml`` loads a file with :func:`load`, builds the scene with :func:`build`,
solves it and writes the outputs (:func:`run`). ``gpd-jax run --print-default`` prints
:data:`DEFAULT`, a complete commented example (the plate with a central hole of the seed
paper's Fig. 6, the same problem as ``gpd-jax plate-hole``).

The schema is :class:`SceneFile`, a tree of pydantic models, one per section. Missing, misspelt
(with the closest valid key suggested), mistyped and out-of-range keys raise
:class:`SceneFileError` (a ValueError) with one line naming the key as written in the file,
e.g. ``material.E must be > 0 (got -1)`` or ``load[0].set names no set``. A new section is one
model class and one field of :class:`SceneFile` (an array of tables ``[[name]]``:
``name: Tables[Model] = []``), read in :func:`build`. ``SceneFile.model_json_schema(by_alias=True)``
is the JSON Schema of a scene file, for editors that check TOML against one.
"""

from __future__ import annotations

import difflib
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import numpy as np
from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import PydanticCustomError

from .kernels import KERNELS
from .materials import MODELS
from .solvers import METHODS
from .solvers.static import PRECONDITIONERS


class SceneFileError(ValueError):
    """A scene file that does not follow :class:`SceneFile`; the one-line message names the key."""


def _suggest(word: str, allowed, listing: bool = True) -> str:
    close = difflib.get_close_matches(word, list(allowed), n=1, cutoff=0.6)
    if close:
        return f"; did you mean {close[0]!r}?"
    return f"; allowed keys: {', '.join(sorted(allowed))}" if listing else ""


def _rule(key: str, text: str, kind: str = "rule") -> PydanticCustomError:
    """An error of the table being validated: ``key`` (dotted, relative to that table; "" for
    the table itself) and the text that follows it in the message."""
    return PydanticCustomError(kind, text, {"key": key, "text": text})


# ---------------------------------------------------------------------------- schema
class _Table(BaseModel):
    """A TOML table: no unknown key, strict types (an integer is also a number; nothing else
    converts), finite numbers."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data):
        keys = [field.alias or name for name, field in cls.model_fields.items()]
        for key in data if isinstance(data, dict) else ():
            if key not in keys:
                raise PydanticCustomError("unknown_key", "unknown key", {"key": key, "hint": _suggest(key, keys)})
        return data


def _open_interval(lo: float, hi: float):
    def check(value):
        if not lo < value < hi:
            raise _rule("", f"must be in ({lo}, {hi}) (got {value!r})")
        return value

    return AfterValidator(check)


def _horizon_or_thickness(value):
    if value == "horizon" or (type(value) in (int, float) and math.isfinite(value) and value > 0):
        return value
    raise _rule("", f'must be "horizon" or a thickness > 0 [m] (got {value!r})')


T = TypeVar("T")
Positive = Annotated[float, Field(gt=0)]
PositiveInt = Annotated[int, Field(gt=0)]
Vector = Annotated[list[float], Field(min_length=1)]
#: an array of tables ``[[name]]``; a single table ``[name]`` is read as one entry
Tables = Annotated[list[T], BeforeValidator(lambda v: [v] if isinstance(v, dict) else v)]


def _same_length(table, first: str, second: str) -> None:
    a, b = getattr(table, first), getattr(table, second)
    if len(a) != len(b):
        raise _rule(second, f"must have as many components as {first} (got {a}, {b})")


def _ordered(table, op: str) -> None:
    """``table.upper`` op ``table.lower`` in every component (op: ">" or ">=")."""
    _same_length(table, "lower", "upper")
    if not all(hi > lo if op == ">" else hi >= lo for lo, hi in zip(table.lower, table.upper)):
        raise _rule("upper", f"must be {op} lower in every component (got lower = {table.lower}, upper = {table.upper})")


def _need(table, by: str, keys: dict) -> None:
    """The keys that ``table.<by>``'s value requires, e.g. ``_need(load, "type", {"force": ("force",)})``."""
    value = getattr(table, by)
    for key in keys.get(value, ()):
        if getattr(table, key) is None:
            raise _rule(key, f"{by} = {value!r}", kind="missing_for")


class Box(_Table):
    """An axis-aligned box [m]: the particles with lower <= x <= upper."""

    lower: Vector
    upper: Vector

    @model_validator(mode="after")
    def _check(self):
        _ordered(self, ">=")
        return self


class HalfSpace(_Table):
    """The particles with (x - point)·normal >= 0 [m]."""

    point: Vector
    normal: Vector

    @model_validator(mode="after")
    def _check(self):
        _same_length(self, "point", "normal")
        if not any(self.normal):
            raise _rule("normal", f"must not be zero (got {self.normal})")
        return self


class Region(_Table):
    """``[sets.NAME]``: a box or a half-space."""

    box: Box | None = None
    half_space: HalfSpace | None = None

    @model_validator(mode="after")
    def _exactly_one(self):
        names = [k for k in ("set", "box", "half_space") if k in type(self).model_fields]
        given = [k for k in names if getattr(self, k) is not None]
        if len(given) != 1:
            raise _rule("", f"must name exactly one of {', '.join(map(repr, names))} (got {given or 'none'})")
        return self


class Target(Region):
    """What a boundary condition acts on: a named ``set``, or an inline ``box`` or ``half_space``."""

    set: str | None = None


class Geometry(_Table):
    """``[geometry]``: the particle cloud; lengths in m."""

    shape: Literal["plate_with_hole", "box", "mesh"]
    side: Positive = 0.05
    radius: Positive = 0.005
    clamp_layer: Annotated[Any, AfterValidator(_horizon_or_thickness)] = "horizon"
    lower: Vector | None = None
    upper: Vector | None = None
    file: str | None = None
    mode: Literal["cells", "nodes"] = "cells"
    spacing: Positive | None = None
    thickness: Positive | None = None

    @model_validator(mode="after")
    def _shape_keys(self):
        _need(self, "shape", {"plate_with_hole": ("spacing", "thickness"), "box": ("lower", "upper", "spacing"), "mesh": ("file",)})
        if self.shape == "plate_with_hole" and not self.radius < self.side / 2:
            raise _rule("radius", f"must be < side/2 = {self.side / 2} (got {self.radius})")
        if self.shape == "box":
            if len(self.lower) not in (2, 3):
                raise _rule("lower", f"must have 2 or 3 components (got {self.lower})")
            _ordered(self, ">")
        return self


class Horizon(_Table):
    """``[horizon]``: δ = m Δx, or ``delta`` [m] itself (it takes precedence over m)."""

    m: Annotated[float, Field(ge=1)] = 3.0
    delta: Positive | None = None
    horizon_max: Positive | None = None
    kernel: Literal[tuple(KERNELS)] = "constant"


class Material(_Table):
    """``[material]``: E [Pa], nu, density [kg/m^3]."""

    model: Literal[tuple(MODELS)] = "bond"
    E: Positive
    nu: Annotated[float, _open_interval(-1.0, 0.5)] | None = None
    density: Positive = 7850.0
    plane: Literal["plane_stress", "plane_strain", "3d"] = "plane_stress"


class Dirichlet(Target):
    """``[[dirichlet]]``: a prescribed displacement ``value`` [m] (default 0) on ``components`` (default all)."""

    value: Vector | None = None
    components: Annotated[list[Annotated[int, Field(ge=0)]], Field(min_length=1)] | None = None


class Mirror(Target):
    """``[[mirror]]``: u(x) = scale · u(image of x across the plane x[axis] = at [m])."""

    axis: Annotated[int, Field(ge=0)]
    at: float
    scale: float = -1.0


class Load(Target):
    """``[[load]]``: a traction [Pa] over ``area`` [m^2], a total force [N] or a body force density [N/m^3]."""

    type: Literal["traction", "force", "body_force"]
    traction: Vector | None = None
    area: Positive | None = None
    force: Vector | None = None
    density: Vector | None = None

    @model_validator(mode="after")
    def _type_keys(self):
        _need(self, "type", {"traction": ("traction", "area"), "force": ("force",), "body_force": ("density",)})
        return self


#: the [solver] keys of each method (the others are options of another method)
SOLVER_KEYS = {"static": ("rtol", "max_steps", "krylov", "preconditioner"),
               "relaxation": ("rtol", "max_steps", "chunk", "progress", "load_steps", "reaction"),
               "verlet": ("steps", "dt", "progress", "reaction")}


class Solver(_Table):
    """``[solver]``: the method and its options (:func:`gpd_jax.solve`); dt in s."""

    method: Literal[METHODS] = "static"
    rtol: Positive | None = None
    max_steps: PositiveInt | None = None
    krylov: Literal["auto", "cg", "bicgstab", "gmres"] | None = None
    preconditioner: Literal[PRECONDITIONERS] | None = None
    chunk: PositiveInt | None = None
    steps: PositiveInt | None = None
    dt: Positive | None = None
    progress: bool | None = None
    load_steps: PositiveInt | None = None
    reaction: str | None = None
    devices: PositiveInt | None = None

    @model_validator(mode="after")
    def _method_keys(self):
        allowed = SOLVER_KEYS[self.method]
        for key in self.model_fields_set - {"method", "devices", *allowed}:
            raise _rule(key, f"does not apply to method = {self.method!r} (its keys: {', '.join(allowed)})")
        _need(self, "method", {"verlet": ("steps",)})
        return self


class Damage(_Table):
    """``[damage]``: bond breaking (:class:`gpd_jax.damage.CriticalStretch`): the fracture energy
    G0 [J/m^2] and the transition width ``smooth`` in units of the critical stretch (0: sharp)."""

    model: Literal["critical_stretch"] = "critical_stretch"
    fracture_energy: Positive
    smooth: Annotated[float, Field(ge=0)] = 0.0


#: the keys of a [[crack]] of each dimension
CRACK_KEYS = {2: ("start", "end"), 3: ("corner", "edge_a", "edge_b")}


class Crack(_Table):
    """``[[crack]]``: a pre-crack (:func:`gpd_jax.damage.precrack`) [m]: the segment from
    ``start`` to ``end`` (2-D), or the parallelogram ``corner`` + a ``edge_a`` + b ``edge_b``,
    0 <= a, b <= 1 (3-D)."""

    start: Vector | None = None
    end: Vector | None = None
    corner: Vector | None = None
    edge_a: Vector | None = None
    edge_b: Vector | None = None

    @model_validator(mode="after")
    def _one_shape(self):
        given = [k for k in ("start", "end", "corner", "edge_a", "edge_b") if getattr(self, k) is not None]
        dims = [d for d, keys in CRACK_KEYS.items() if set(given) == set(keys)]
        if not dims:
            raise _rule("", "must give start and end (a 2-D segment) or corner, edge_a and edge_b (a 3-D parallelogram) "
                        f"(got {', '.join(given) or 'none'})")
        d = dims[0]
        for key in CRACK_KEYS[d]:
            if len(getattr(self, key)) != d:
                raise _rule(key, f"must have {d} components (got {getattr(self, key)})")
        if d == 2 and self.start == self.end:
            raise _rule("end", f"must differ from start (got {self.end})")
        if d == 3 and not np.linalg.norm(np.cross(self.edge_a, self.edge_b)) > 0:
            raise _rule("edge_b", f"must be non-zero and not parallel to edge_a (got edge_a = {self.edge_a}, edge_b = {self.edge_b})")
        return self


class Output(_Table):
    """``[output]``: what :func:`run` writes, and where."""

    dir: str = "results"
    vtu: bool = True
    json_: bool = Field(True, alias="json")
    png: bool = True
    compare_fem: bool = False
    float32: bool = False
    every: PositiveInt | None = None


class SceneFile(_Table):
    """A whole scene file: one field per section (``[geometry]`` and ``[material]`` required)."""

    geometry: Geometry
    horizon: Horizon = Field(default_factory=Horizon)
    material: Material
    sets: dict[str, Region] = {}
    dirichlet: Tables[Dirichlet] = []
    mirror: Tables[Mirror] = []
    load: Tables[Load] = []
    damage: Damage | None = None
    crack: Tables[Crack] = []
    solver: Solver = Field(default_factory=Solver)
    output: Output = Field(default_factory=Output)

    @model_validator(mode="after")
    def _across_sections(self):
        method = self.solver.method
        if self.crack and self.damage is None:
            raise _rule("crack", "needs a [damage] table (a pre-crack removes bonds of a damage model)")
        if self.damage is not None:
            if self.material.model not in ("bond", "lps"):
                raise _rule("damage", f"applies to material.model = 'bond' or 'lps' (got {self.material.model!r})")
            if method == "static":
                raise _rule("solver.method", "must be 'verlet' or 'relaxation' (with load_steps) for a scene with [damage] "
                            "(got 'static')")
            if method == "relaxation" and self.solver.load_steps is None:
                raise _rule("solver.load_steps", "method = 'relaxation' with [damage]", kind="missing_for")
        elif self.solver.load_steps is not None:
            raise _rule("solver.load_steps", "applies to scenes with [damage] only (quasi-static load stepping)")
        elif self.solver.reaction is not None and method == "relaxation":
            raise _rule("solver.reaction", "applies to method = 'verlet', or to 'relaxation' with [damage] (load stepping)")
        if self.output.compare_fem and self.geometry.shape != "plate_with_hole":
            raise _rule("output.compare_fem", "applies to geometry.shape = 'plate_with_hole' only")
        if self.output.every is not None and self.solver.method != "verlet":
            raise _rule("output.every", f"applies to solver.method = 'verlet' only (got {self.solver.method!r})")
        return self


DEFAULT = '''\
# gpd-jax scene file: the plate with a central hole under tension (seed paper Fig. 6).
# SI units throughout. `gpd-jax run this.toml` solves it; the result equals `gpd-jax plate-hole`.

[geometry]
shape = "plate_with_hole"   # "plate_with_hole" | "box" (lower, upper) | "mesh" (file, mode)
side = 0.05                 # square side a [m], centred at the origin
radius = 0.005              # hole radius r [m]
spacing = 5e-4              # particle spacing Δx [m] (mesh: default from the mean cell size)
thickness = 1e-3            # out-of-plane thickness [m] (2-D)
clamp_layer = "horizon"     # fictitious layer below y = -a/2: "horizon" (ceil(δ/Δx) rows) or a thickness [m]
# named sets of this shape: plate, clamp, top, bottom, left, right, hole
# box:  lower = [0.0, 0.0]   upper = [1.0, 0.2]        (named sets: none; define them under [sets])
# mesh: file = "plate_with_hole.msh" (relative to this file, or shipped in gpd_jax/data)
#       mode = "cells" (one particle per cell) | "nodes" (one per node, lumped volume); sets = physical groups

[horizon]
m = 3.0                     # δ = m Δx
# delta = 1.5e-3            # or the horizon δ [m] itself
# horizon_max = 1.5e-3      # neighbour search radius (default δ)
kernel = "constant"         # influence function ω: "constant" | "conical" | "gaussian" | "cubic_spline" | "wendland_c2"

[material]
model = "bond"              # "bond" (bond-based PD) | "lps" (state-based) | "correspondence"
E = 200e9                   # Young's modulus [Pa]
nu = 0.3333333333333333     # Poisson ratio (bond-based: 1/3 in plane stress)
density = 7850.0            # [kg/m^3]
plane = "plane_stress"      # "plane_stress" | "plane_strain" | "3d" (plate_with_hole `thickness` thick, 3-D box or mesh)

# [sets.grip]               # extra named sets: a box or a half-space {point, normal} (x·n >= p·n)
# box = { lower = [-0.025, 0.02], upper = [0.025, 0.025] }
# half_space = { point = [0.0, 0.02], normal = [0.0, 1.0] }

# boundary conditions act on a named `set`, or on an inline `box` / `half_space`
# [[dirichlet]]             # prescribed displacement
# set = "clamp"
# value = [0.0, 0.0]        # [m] (default 0)
# components = [0, 1]       # (default all)

[[mirror]]                  # antisymmetric ghost clamp: u(x) = scale · u(mirror image of x), u = 0 on the plane
set = "clamp"
axis = 1                    # mirror across the plane x[axis] = at
at = -0.025
scale = -1.0

[[load]]
type = "traction"           # "traction" (traction [Pa] × area [m^2]) | "force" (total force [N]) | "body_force" (density [N/m^3])
set = "top"
traction = [0.0, 1e8]       # σ0 = 5000 N / (a · thickness)
area = 5e-5                 # a · thickness [m^2]

# [damage]                  # bond breaking (then solver.method = "verlet", or "relaxation" with load_steps)
# model = "critical_stretch"
# fracture_energy = 3.8     # G0 [J/m^2]
# smooth = 0.0              # 0: sharp; w > 0: a transition of width w·s0 (differentiable)
# [[crack]]                 # a pre-crack (needs [damage]): 2-D start, end; 3-D corner, edge_a, edge_b [m]
# start = [-0.025, 0.0]
# end = [-0.015, 0.0]

[solver]
method = "static"           # "static" (Krylov) | "relaxation" (adaptive dynamic relaxation) | "verlet" (needs steps)
# rtol = 1e-8
# max_steps = 20000
# krylov = "auto"           # static: "auto" | "cg" | "bicgstab" | "gmres"
# preconditioner = "auto"   # static: "auto" | "jacobi" | "multigrid"
# chunk = 200               # relaxation: steps per compiled chunk
# steps = 1000              # verlet: number of steps
# dt = 1e-8                 # verlet: time step [s] (default 0.8 × stable)
# progress = true           # progress bar (relaxation, verlet; default: on in a terminal)
# load_steps = 10           # relaxation with [damage]: quasi-static load steps, each relaxed to rtol
# reaction = "top"          # relaxation with [damage]: the set whose support force result.json records per step
# devices = 2               # shard the grid stencil's bond sums over this many of jax.devices() (default: one device)

[output]
dir = "results"             # output folder (created)
vtu = true                  # particles.vtu: u, stress (and u_fem, error) for ParaView
json = true                 # result.json: summary numbers
png = true                  # displacement.png
compare_fem = true          # plate_with_hole only: compare with the FEM reference (gpd_jax.fem)
float32 = false
# every = 100               # verlet: also write series.xdmf + series.h5 (ParaView time series of u, damage) every 100 steps
'''


_TYPES = {"float_type": "must be a number", "int_type": "must be an integer", "bool_type": "must be true or false",
          "string_type": "must be a string", "list_type": "must be a list", "model_type": "must be a table",
          "dict_type": "must be a table", "finite_number": "must be finite", "too_short": "must not be empty"}
_BOUNDS = {"greater_than": ("gt", ">"), "greater_than_equal": ("ge", ">="), "less_than": ("lt", "<"),
           "less_than_equal": ("le", "<=")}


def _key(loc) -> str:
    """A pydantic location as the key is written in the file: ``load[0].set``, ``sets.grip.box``."""
    text = ""
    for part in loc:
        text += f"[{part}]" if isinstance(part, int) else f".{part}" if text else str(part)
    return text


def _message(error: dict) -> str:
    """One pydantic error (of ``ValidationError.errors()``) as one line naming the key."""
    kind, loc, ctx, got = error["type"], error["loc"], error.get("ctx") or {}, error.get("input")
    if kind == "unknown_key":
        return f"unknown key {_key((*loc, ctx['key']))}{ctx['hint']}" if loc else f"unknown section [{ctx['key']}]{ctx['hint']}"
    where = _key((*loc, *ctx["key"].split("."))) if ctx.get("key") else _key(loc) or "the scene file"
    if kind == "missing":
        return f"missing section [{where}] (required)" if len(loc) == 1 else f"missing key {where} (required)"
    if kind == "missing_for":
        return f"missing key {where} (required for {ctx['text']})"
    if kind == "rule":
        return f"{where} {ctx['text']}"
    if kind == "literal_error":
        hint = _suggest(got, re.findall(r"'([^']*)'", ctx["expected"]), listing=False) if isinstance(got, str) else ""
        return f"{where} must be {ctx['expected']} (got {got!r}){hint}"
    if kind in _BOUNDS:
        name, op = _BOUNDS[kind]
        text = f"must be {op} {ctx[name]:g}"
    else:
        text = _TYPES.get(kind, error["msg"])
    return f"{where} {text} (got {got!r})"


def validate(config: dict) -> dict:
    """Check a parsed scene file against :class:`SceneFile`; return it as nested dicts with every
    default filled in. Raises :class:`SceneFileError` with the first error."""
    try:
        model = SceneFile.model_validate(config)
    except ValidationError as e:
        errors = e.errors()
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise SceneFileError(_message(errors[0]) + more) from None
    return model.model_dump(by_alias=True)


def _set_key(config: dict, assignment: str) -> None:
    """Apply one ``section.key=value`` override (value parsed as TOML, else a string); in an
    array of tables it sets the first entry's key."""
    if "=" not in assignment or "." not in assignment.split("=", 1)[0]:
        raise SceneFileError(f"an override must read section.key=value (got {assignment!r})")
    path, raw = assignment.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    *sections, key = path.strip().split(".")
    table = config
    for s in sections:
        table = table.setdefault(s, {})
        if isinstance(table, list) and table:  # [[load]] etc.: override the first entry
            table = table[0]
        if not isinstance(table, dict):
            raise SceneFileError(f"override {assignment!r}: {s} is not a table")
    table[key] = value


def load(source, overrides=()) -> dict:
    """Read and validate a scene file (a path, or TOML text when it contains a newline).
    ``overrides``: "section.key=value" strings applied before validation. The file's folder
    is kept as ``config["_base"]`` for relative mesh paths."""
    if isinstance(source, (str, Path)) and "\n" not in str(source):
        path = Path(source)
        if not path.is_file():
            raise FileNotFoundError(f"scene file {str(path)!r} does not exist")
        text, base = path.read_text(), path.resolve().parent
    else:
        text, base = str(source), Path.cwd()
    try:
        config = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneFileError(f"scene file is not valid TOML: {e}") from None
    for o in overrides:
        _set_key(config, o)
    out = validate(config)
    out["_base"] = base
    return out


def default() -> dict:
    """The validated :data:`DEFAULT` scene."""
    return load(DEFAULT)


# ---------------------------------------------------------------------------- building
def _region_indices(x: np.ndarray, region: dict, where: str) -> np.ndarray:
    d = x.shape[1]
    (kind, r), = ((k, v) for k, v in region.items() if v is not None)
    if kind == "box":
        lo, hi = np.asarray(r["lower"], float), np.asarray(r["upper"], float)
        if lo.shape != (d,) or hi.shape != (d,):
            raise SceneFileError(f"{where}.box.lower and upper must have {d} components (got {r['lower']}, {r['upper']})")
        idx = np.flatnonzero(np.all((x >= lo) & (x <= hi), axis=1))
    else:
        p, n = np.asarray(r["point"], float), np.asarray(r["normal"], float)
        if p.shape != (d,) or n.shape != (d,):
            raise SceneFileError(f"{where}.half_space.point and normal must have {d} components (got {r['point']}, {r['normal']})")
        idx = np.flatnonzero((x - p) @ n >= 0)
    if idx.size == 0:
        raise SceneFileError(f"{where} selects no particle")
    return idx


def _target(item: dict, where: str, x, sets) -> np.ndarray:
    if item["set"] is not None:
        if item["set"] not in sets:
            named = f"; named sets: {', '.join(sorted(sets))}" if sets else "; the scene has no named sets"
            raise SceneFileError(f"{where}.set names no set: {item['set']!r}{_suggest(item['set'], sets, listing=False) or named}")
        return np.asarray(sets[item["set"]])
    return _region_indices(x, {k: item[k] for k in ("box", "half_space")}, where)


def _vector(value, d: int, where: str) -> np.ndarray:
    v = np.asarray(value, float)
    if v.shape != (d,):
        raise SceneFileError(f"{where} must have {d} components (the dimension of the geometry) (got {value!r})")
    return v


def geometry(config: dict):
    """(particles, sets, horizon, horizon_max) of a validated config."""
    from . import geometry as geo
    from . import io

    g, h = config["geometry"], config["horizon"]
    if g["shape"] == "mesh":
        file = Path(g["file"])
        if not file.is_absolute():
            local = Path(config.get("_base", Path.cwd())) / file
            file = local if local.is_file() else Path(io.__file__).parent / "data" / file
        if not file.is_file():
            raise SceneFileError(f"geometry.file {g['file']!r} is neither a file nor shipped in gpd_jax/data")
        particles, sets = geo.from_mesh(file, g["mode"], thickness=g["thickness"], spacing=g["spacing"])
        dx = particles.spacing
    else:
        dx = g["spacing"]
    delta = h["delta"] if h["delta"] is not None else h["m"] * dx
    horizon_max = h["horizon_max"] or delta
    if horizon_max < delta:
        raise SceneFileError(f"horizon.horizon_max must be >= the horizon δ = {delta:g} m (got {horizon_max:g})")
    if g["shape"] == "plate_with_hole":
        layer = np.ceil(horizon_max / dx) * dx if g["clamp_layer"] == "horizon" else float(g["clamp_layer"])
        dim = 3 if config["material"]["plane"] == "3d" else 2  # the solid plate, -thickness/2 <= z <= thickness/2
        particles, sets = geo.plate_with_hole(g["side"], g["radius"], dx, thickness=g["thickness"], clamp_layer=layer, dim=dim)
    elif g["shape"] == "box":
        particles, sets = geo.grid(g["lower"], g["upper"], dx, thickness=g["thickness"]), {}
    x = np.asarray(particles.x)
    sets = {k: np.asarray(v) for k, v in sets.items()}
    for name, region in config["sets"].items():
        sets[name] = _region_indices(x, region, f"sets.{name}")
    return particles, sets, delta, horizon_max


def build(config: dict):
    """The :class:`~gpd_jax.Scene` of a validated config (see :func:`load`)."""
    from scipy.spatial import cKDTree

    from . import materials, neighbours
    from .scene import BodyForce, Dirichlet, Force, Ghost, Scene, Traction

    particles, sets, delta, horizon_max = geometry(config)
    x = np.asarray(particles.x)
    d = x.shape[1]
    m = config["material"]
    thickness = config["geometry"]["thickness"] or 1.0
    nu = m["nu"] if m["nu"] is not None else (1.0 / 3.0 if d == 2 else 0.25)
    material = materials.MODELS[m["model"]](E=m["E"], nu=nu, density=m["density"], thickness=thickness, plane=m["plane"])
    dirichlet = []
    for k, bc in enumerate(config["dirichlet"]):
        idx = _target(bc, f"dirichlet[{k}]", x, sets)
        value = np.zeros(d) if bc["value"] is None else _vector(bc["value"], d, f"dirichlet[{k}].value")
        comps = None if bc["components"] is None else tuple(bc["components"])
        if comps is not None and any(c >= d or c < 0 for c in comps):
            raise SceneFileError(f"dirichlet[{k}].components must lie in [0, {d - 1}] (got {list(comps)})")
        dirichlet.append(Dirichlet(idx, value, comps))
    ghosts = []
    tree = cKDTree(x)
    for k, g in enumerate(config["mirror"]):
        idx = _target(g, f"mirror[{k}]", x, sets)
        if g["axis"] >= d:
            raise SceneFileError(f"mirror[{k}].axis must lie in [0, {d - 1}] (got {g['axis']})")
        image = x[idx].copy()
        image[:, g["axis"]] = 2 * g["at"] - image[:, g["axis"]]
        ghosts.append(Ghost(idx, tree.query(image)[1], g["scale"]))
    loads = []
    for k, load in enumerate(config["load"]):
        idx = _target(load, f"load[{k}]", x, sets)
        if load["type"] == "traction":
            loads.append(Traction(idx, _vector(load["traction"], d, f"load[{k}].traction"), load["area"]))
        elif load["type"] == "force":  # a total force [N], spread over the particles by volume
            loads.append(Force(idx, _vector(load["force"], d, f"load[{k}].force")))
        else:
            loads.append(BodyForce(idx, _vector(load["density"], d, f"load[{k}].density")))
    bonds = neighbours.build(particles, horizon_max)
    model, cracks = _damage_and_cracks(config, particles, bonds)
    return Scene(particles, bonds, material, delta, dirichlet=dirichlet, ghosts=ghosts, loads=loads, sets=sets,
                 kernel=config["horizon"]["kernel"], damage=model, cracks=cracks)


def _damage_and_cracks(config: dict, particles, bonds):
    """The damage model of [damage] (None without one) and the pre-cracks of [[crack]]."""
    from . import damage

    if config["damage"] is None:
        return None, []
    d = particles.dim
    cracks = []
    for k, c in enumerate(config["crack"]):
        dim = 2 if c["start"] is not None else 3
        if dim != d:
            raise SceneFileError(f"crack[{k}] is a {dim}-D crack ({', '.join(CRACK_KEYS[dim])}); the geometry is {d}-D "
                                 f"(give {', '.join(CRACK_KEYS[d])})")
        cracks.append(damage.precrack(*(c[key] for key in CRACK_KEYS[dim])))
    try:
        damage.intact_bonds(cracks, particles, bonds, name="crack")
    except ValueError as e:  # a crack that cuts no bond: it lies outside the body
        raise SceneFileError(str(e)) from None
    m = config["damage"]
    return damage.CriticalStretch(m["fracture_energy"], smooth=m["smooth"]), cracks


def device_mesh(devices: int | None, name: str = "devices"):
    """A one-axis :class:`jax.sharding.Mesh` ("x",) over the first ``devices`` of
    :func:`jax.devices`, None for None. ``name`` is the option as the user writes it
    (``--devices``, ``solver.devices``); ValueError when ``devices`` is not an integer in
    [1, jax.device_count()]."""
    if devices is None:
        return None
    import jax
    from jax.sharding import Mesh

    available = jax.device_count()
    if isinstance(devices, bool) or not isinstance(devices, int) or not 1 <= devices <= available:
        raise SceneFileError(f"{name} must be an integer in [1, {available}], the number of devices JAX sees (got {devices!r}); "
                             "for N devices on a CPU set XLA_FLAGS=--xla_force_host_platform_device_count=N before starting")
    return Mesh(np.array(jax.devices()[:devices]), ("x",))


def solver_options(config: dict) -> dict:
    """Keyword arguments of :func:`gpd_jax.solve` from the [solver] table (None entries dropped;
    ``devices`` is not one: :func:`run` shards the scene over them)."""
    s = dict(config["solver"])
    method = s.pop("method")
    s.pop("devices", None)
    return {"method": method, **{k: v for k, v in s.items() if v is not None}}


@dataclass
class RunResult:
    """What :func:`run` computed: the scene, the solution, the summary and the files written."""

    scene: object
    solution: object
    summary: dict
    files: list


def run(config: dict, *, out=None, progress: bool | None = None, log=print) -> RunResult:
    """Build, solve and write the outputs of a validated config; returns a :class:`RunResult`.
    ``out`` overrides ``output.dir``; ``progress`` overrides ``solver.progress``."""
    import json
    import time

    import jax

    from . import io, postprocess
    from .solvers import solve

    o = config["output"]
    mesh = device_mesh(config["solver"].get("devices"), "solver.devices")
    t0 = time.perf_counter()
    scene = build(config)
    solved = scene
    if mesh is not None:  # the bond sums in slabs over the devices (gpd_jax.distributed.shard)
        from .distributed import shard

        solved = shard(scene, mesh)
    setup = time.perf_counter() - t0
    options = solver_options(config)
    method = options.pop("method")
    if method == "static":
        options.pop("progress", None)
    else:
        options["progress"] = progress if progress is not None else options.get("progress", "auto")
    t0 = time.perf_counter()
    if method == "verlet" and o["every"]:  # snapshots in the solution's history, one frame each
        options["save_every"] = min(o["every"], options["steps"])
    sol = jax.block_until_ready(solve(solved, method, **options))
    wall = time.perf_counter() - t0
    times, frames = _snapshots(scene, sol)
    u, x = np.asarray(sol.u), np.asarray(scene.particles.x)
    summary = {"particles": int(scene.particles.n), "bonds": int(scene.bonds.n_bonds), "spacing": scene.particles.spacing,
               "horizon": float(scene.horizon), "model": config["material"]["model"], "method": method,
               "iterations": int(sol.iterations), "residual": float(sol.residual), "converged": bool(sol.converged),
               "max_abs_u": float(np.abs(u).max()), "time_setup_s": setup, "time_solve_s": wall}
    if method == "verlet" and "reaction" in (sol.history or {}):  # the support force of solver.reaction, every step
        summary["reaction_N"] = np.asarray(sol.history["reaction"]).tolist()
    if sol.damage is not None:
        summary.update(_fracture_summary(config, scene, sol, times, frames))
    for name in ("top",):
        if name in scene.sets:
            summary[f"mean_u_{name}"] = u[np.asarray(scene.sets[name])].mean(axis=0).tolist()
    keep = np.asarray(scene.sets["plate"]) if "plate" in scene.sets else np.arange(len(x))
    fields = {"u": u[keep], "stress": np.asarray(postprocess.stress(sol.u, scene))[keep]}
    if method != "static":
        fields["v"] = np.asarray(sol.v)[keep]
    if sol.damage is not None:
        fields["damage"] = np.asarray(sol.damage)[keep]
    if o["compare_fem"]:
        from . import fem

        g = config["geometry"]
        ref = fem.plate_with_hole_fem(side=g["side"], radius=g["radius"], thickness=float(scene.material.thickness),
                                      E=float(scene.material.E), nu=float(scene.material.nu))
        u_fem = ref.displacement_at(x[keep])
        fields["u_fem"], fields["error"] = u_fem, u[keep] - u_fem
        summary["error_l2"] = float(np.linalg.norm(u[keep] - u_fem) / np.linalg.norm(u_fem))
    folder = Path(out if out is not None else o["dir"])
    folder.mkdir(parents=True, exist_ok=True)
    files = []
    if o["json"]:
        (folder / "result.json").write_text(json.dumps(summary, indent=2))
        files.append(folder / "result.json")
    if o["vtu"]:
        files.append(io.write_vtu(folder / "particles.vtu", x[keep], fields))
    if frames:
        files.append(io.write_xdmf_series(folder / "series.xdmf", x[keep], times, [{k: v[keep] for k, v in f.items()}
                                                                                for f in frames], data_format="HDF"))
    if o["png"] and x.shape[1] == 2:
        from . import plot

        if "u_fem" in fields:
            fig = plot.compare_fields(x[keep], u[keep, 1], fields["u_fem"][:, 1], title="scene file: u_y against FEM")
        else:
            fig = plot.field(x[keep], u[keep], title="displacement")
        fig.savefig(folder / "displacement.png", dpi=120)
        import matplotlib.pyplot as plt

        plt.close(fig)
        files.append(folder / "displacement.png")
        if "damage" in fields:
            tips = summary["crack"]["tips"][-1] if "crack" in summary else None
            fig = plot.damage(x[keep], fields["damage"], tips=tips, title=f"damage at the end ({method})")
            fig.savefig(folder / "damage.png", dpi=150)
            plt.close(fig)
            files.append(folder / "damage.png")
    log(f"{summary['particles']} particles, {summary['bonds']} bonds; {method}: {summary['iterations']} iterations, "
        f"residual {summary['residual']:.2e}, converged {summary['converged']}; solve {wall:.2f} s")
    if "crack" in summary:
        c = summary["crack"]
        log(f"{c['tips_at_end']} crack tip(s) at the end; crack length {1e3 * c['length_m'][-1]:.1f} mm, growing at up to "
            f"{c['max_speed_m_s']:.0f} m/s between frames")
    if "error_l2" in summary:
        log(f"relative L2 error of u against FEM: {100 * summary['error_l2']:.3f} %")
    log("wrote " + ", ".join(map(str, files)))
    return RunResult(scene, sol, summary, files)


def _snapshots(scene, sol) -> tuple[list, list]:
    """(times [s], frames) of a Verlet run's snapshots (``save_every``): per frame ``u`` [m] and,
    with a damage model, ``damage`` [-]; empty without snapshots."""
    h = sol.history or {}
    if "time" not in h:
        return [], []
    frames = [{"u": np.asarray(u)} for u in h["u"]]
    for frame, phi in zip(frames, h.get("damage", ())):
        frame["damage"] = np.asarray(phi)
    return [float(t) for t in np.asarray(h["time"])], frames


def _fracture_summary(config: dict, scene, sol, times, frames) -> dict:
    """The fracture numbers of ``result.json``: the mean damage Σ φ_i V_i / Σ V_i [-]; per load
    step of a load-stepped relaxation its load factor, support force [N], mean damage and
    convergence; for the Verlet snapshots of a scene with a [[crack]], the crack tips of each
    frame (:func:`gpd_jax.postprocess.crack_tips` from the first crack's segment in 2-D; in 3-D
    from its parallelogram, the tips of the crack's trace in the mid-plane across the body's
    thinnest axis) [m], the crack length to each tip along the cracked particles [m], and the
    speed of the crack [m/s]: the growth of its longest length since the frame before (since
    t = 0, length 0)."""
    from . import postprocess

    volume = np.asarray(scene.volume)
    out = {"damage_mean": float(np.sum(np.asarray(sol.damage) * volume) / np.sum(volume))}
    h = sol.history or {}
    if "load_factor" in h:
        out["load_steps"] = {"load_factor": np.asarray(h["load_factor"]).tolist(),
                             "reaction_N": np.asarray(h["reaction"]).tolist(),
                             "damage_mean": np.asarray(h["damage"]).tolist(),
                             "converged": np.asarray(h["converged"]).tolist()}
    if not frames or "damage" not in frames[0] or not config["crack"]:
        return out
    first = config["crack"][0]
    x = np.asarray(scene.particles.x)
    origin = [first[key] for key in CRACK_KEYS[x.shape[1]]]
    tips, lengths, longest, speeds = [], [], [], []
    before, t_before = 0.0, 0.0
    if x.shape[1] == 3 and postprocess.patch_trace(origin, *postprocess.section_layer(x)[1:]) is None:
        out["crack_note"] = "the first [[crack]] does not cross the mid-plane of the body: no crack tips"
        return out
    for t, frame in zip(times, frames):
        found = postprocess.crack_tips(x, frame["damage"], origin, spacing=scene.particles.spacing)
        tips.append(np.asarray(found.tips).tolist())
        lengths.append(np.asarray(found.length).tolist())
        now = float(np.max(found.length, initial=0.0))
        longest.append(now)
        speeds.append((now - before) / (t - t_before))
        before, t_before = now, t
    out["crack"] = {"origin": origin, "time_s": list(times), "tips": tips, "tip_length_m": lengths, "length_m": longest,
                    "speed_m_s": speeds, "max_speed_m_s": max(speeds), "tips_at_end": len(tips[-1])}
    return out


__all__ = ["DEFAULT", "SceneFile", "SceneFileError", "build", "default", "load", "run", "validate"]

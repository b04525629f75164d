"""The package's modules import one way: each imports only modules above it in ``LAYERS``.

``LAYERS`` is the layer order, top first:

1. private helpers: ``_checks``, ``_fused_sum``, ``_mesh``, ``_compilation_cache``, ``progress``;
2. the model: ``geometry``, ``kernels``, ``bonds``, ``neighbours``, ``stencil``, ``operators``,
   ``materials``, ``damage``, ``scene``, ``equations``, and ``lattice`` (the molecular model that
   ``statmech`` coarse-grains);
3. the solvers: ``solvers._common``, ``solvers.multigrid``, ``solvers.static``,
   ``solvers.relaxation``, ``solvers.verlet``, ``solvers.load_steps``, then the package
   ``solvers`` that gathers them,
   ``_xla_partition`` (a scene laid out for XLA's automatic partitioning) and ``distributed``;
4. around a solution: ``io`` (writes fields already computed), ``fem``, ``postprocess``, ``plot``,
   ``statmech``;
5. applications: ``scenes``, ``calibrate``, ``study`` (which fits with ``calibrate``),
   ``scenefile``, ``cli``, and the package ``gpd_jax`` itself.

Every import counts: at module level, inside functions, and under ``typing.TYPE_CHECKING``.
The modules are parsed with :mod:`ast`, not imported.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "gpd_jax"

#: the layer order, top first: a module may import only the modules before it
LAYERS = (
    "_checks", "_fused_sum", "_mesh", "_compilation_cache", "progress",
    "geometry", "kernels", "bonds", "neighbours", "stencil", "operators", "materials", "damage", "scene", "equations",
    "lattice",
    "solvers._common", "solvers.multigrid", "solvers.static", "solvers.relaxation", "solvers.verlet", "solvers.load_steps", "solvers",
    "_xla_partition", "distributed",
    "io", "fem", "postprocess", "plot", "statmech",
    "scenes", "calibrate", "study", "scenefile", "cli", "",
)  # fmt: skip


def module_name(path: Path) -> str:
    """"solvers.static" for gpd_jax/solvers/static.py, "solvers" for its __init__.py, "" for the package's."""
    parts = list(path.relative_to(PACKAGE).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def package_modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def imported(source: str, module: str, is_package: bool, known) -> set[str]:
    """The package's modules (names as in LAYERS) that ``source``, the text of ``module``,
    imports anywhere: relative or absolute, at module level, in functions or under TYPE_CHECKING."""
    here = module.split(".") if module else []
    if not is_package:
        here = here[:-1]  # a module's relative imports start from its package
    found = set()

    def add(name: str) -> None:  # the longest known module that ``name`` (dotted, inside gpd_jax) names
        parts = name.split(".") if name else []
        while parts and ".".join(parts) not in known:
            parts.pop()
        found.add(".".join(parts))

    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name == "gpd_jax" or alias.name.startswith("gpd_jax."):
                    add(alias.name.removeprefix("gpd_jax").lstrip("."))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                up = node.level - 1
                if up > len(here):
                    raise ValueError(f"{module}: relative import beyond the package (level {node.level})")
                parts = here[: len(here) - up] + (node.module.split(".") if node.module else [])
            elif node.module == "gpd_jax" or node.module.startswith("gpd_jax."):
                parts = node.module.split(".")[1:]
            else:
                continue
            target = ".".join(parts)
            for alias in node.names:  # ``from . import x``: x may be a module of its own
                sub = f"{target}.{alias.name}" if target else alias.name
                add(sub if sub in known else target)
    found.discard(module)
    return found


def upward_imports(module: str, source: str, is_package: bool = False, layers=LAYERS) -> list[str]:
    """The imports of ``module`` that break the layer order (modules at or below its layer)."""
    rank = {name: k for k, name in enumerate(layers)}
    if module not in rank:
        return [f"{module!r} is not in LAYERS: add it at its place"]
    deps = imported(source, module, is_package, set(layers) | set(package_modules()))
    return sorted(f"{module or 'gpd_jax'} imports {dep or 'gpd_jax'}" for dep in deps
                  if dep not in rank or rank[dep] >= rank[module])


@pytest.mark.parametrize("module", sorted(package_modules()))
def test_module_imports_only_layers_above_it(module):
    path = package_modules()[module]
    assert upward_imports(module, path.read_text(), path.name == "__init__.py") == []


def test_every_module_has_a_layer():
    assert sorted(set(package_modules()) - set(LAYERS)) == []


@pytest.mark.parametrize(
    ("module", "source", "is_package", "expected"),
    [
        # planted upward imports, each of one form the check must see
        ("geometry", "from .io import read_mesh\n", False, ["geometry imports io"]),
        ("geometry", "def f():\n    from . import scene\n", False, ["geometry imports scene"]),
        ("materials", "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .scene import Scene\n", False, ["materials imports scene"]),
        ("io", "import gpd_jax.postprocess\n", False, ["io imports postprocess"]),
        ("io", "from gpd_jax import postprocess as pp\n", False, ["io imports postprocess"]),
        ("solvers.static", "from ..study import run_plate\n", False, ["solvers.static imports study"]),
        ("solvers.static", "from . import verlet\n", False, ["solvers.static imports solvers.verlet"]),
        ("solvers._common", "from . import Solution\n", False, ["solvers._common imports solvers"]),
        ("scene", "import gpd_jax\n", False, ["scene imports gpd_jax"]),
        ("kernels", "from .kernels import constant\n", False, []),  # itself
        # the same names imported the allowed way
        ("io", "from ._mesh import read_mesh\nimport meshio\n", False, []),
        ("solvers", "from .. import progress\nfrom .static import solve_static\n", True, []),
        ("study", "def f():\n    from .calibrate import calibrate\n", False, []),
        ("cli", "from . import io, plot, study\n", False, []),
    ],
)
def test_planted_imports(module, source, is_package, expected):
    assert upward_imports(module, source, is_package) == expected


def test_unknown_module_is_reported():
    assert upward_imports("newmodule", "import numpy\n") == ["'newmodule' is not in LAYERS: add it at its place"]

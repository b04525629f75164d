"""meshio in and out: particle fields as VTU for ParaView."""

from __future__ import annotations

from pathlib import Path

import meshio
import numpy as np


def write_vtu(path, x, point_data: dict | None = None) -> Path:
    """Write particles at positions ``x`` (N, d) as VTK vertex cells with ``point_data``
    (name -> (N,), (N, k) or (N, d, d) arrays; tensors are flattened row-major, as ParaView
    expects for 3×3). 2-D positions and vectors are padded with a zero z-component."""
    x = np.asarray(x, float)
    n, d = x.shape
    pts = np.zeros((n, 3))
    pts[:, :d] = x
    data = {}
    for name, value in (point_data or {}).items():
        v = np.asarray(value, float)
        if v.shape[0] != n:
            raise ValueError(f"point_data[{name!r}] must have {n} rows to match x; got shape {v.shape}")
        if v.ndim == 2 and v.shape[1] == d and d < 3:
            v = np.concatenate([v, np.zeros((n, 3 - d))], axis=1)
        elif v.ndim == 3:
            full = np.zeros((n, 3, 3))
            full[:, : v.shape[1], : v.shape[2]] = v
            v = full.reshape(n, 9)
        data[name] = v
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meshio.Mesh(pts, [("vertex", np.arange(n).reshape(-1, 1))], point_data=data).write(path)
    return path


def read_vtu(path) -> meshio.Mesh:
    """Read a file written by :func:`write_vtu` (or any mesh meshio reads)."""
    return meshio.read(path)


def read_mesh(path) -> meshio.Mesh:
    """Read any mesh meshio reads (Gmsh ``.msh``, VTU, XDMF, Abaqus ``.inp``, ...); turn it into
    particles with :func:`gpd_jax.geometry.from_mesh`. Raises FileNotFoundError naming the path."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file {str(path)!r} does not exist")
    return meshio.read(path)


def data_path(name: str) -> Path:
    """Path of a file shipped in ``gpd_jax/data`` (e.g. ``"plate_with_hole.msh"``)."""
    path = Path(__file__).parent / "data" / name
    if not path.is_file():
        available = sorted(p.name for p in path.parent.iterdir())
        raise ValueError(f"name must be a file shipped in gpd_jax/data ({available}); got {name!r}")
    return path

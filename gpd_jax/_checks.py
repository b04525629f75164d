"""Input validation shared by the public constructors (host side, before tracing)."""

from __future__ import annotations

import math

import jax
import numpy as np


def is_concrete(*values) -> bool:
    """True when no value is a tracer, i.e. checks can look at the numbers."""
    return not any(isinstance(v, jax.core.Tracer) for v in jax.tree_util.tree_leaves(values))


def positive(name: str, value, *, allow_zero: bool = False) -> None:
    """Raise ValueError unless ``value`` is a finite scalar > 0 (or >= 0)."""
    if not is_concrete(value):
        return
    v = np.asarray(value)
    if v.ndim != 0:
        raise ValueError(f"{name} must be a scalar, got an array of shape {v.shape}")
    v = float(v)
    ok = math.isfinite(v) and (v >= 0 if allow_zero else v > 0)
    if not ok:
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {bound}, got {v!r}")


def in_range(name: str, value, low: float, high: float, *, closed: bool = False) -> None:
    """Raise ValueError unless low < value < high (or low <= value <= high)."""
    if not is_concrete(value):
        return
    v = float(np.asarray(value))
    ok = (low <= v <= high) if closed else (low < v < high)
    if not (math.isfinite(v) and ok):
        lo, hi = ("[", "]") if closed else ("(", ")")
        raise ValueError(f"{name} must lie in {lo}{low}, {high}{hi}, got {v!r}")


def finite_array(name: str, value) -> None:
    """Raise ValueError naming the first non-finite entry of ``value``."""
    if not is_concrete(value):
        return
    a = np.asarray(value)
    bad = ~np.isfinite(a)
    if bad.any():
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name} must be finite; entry {where} is {a[where].item()!r}")


def choice(name: str, value, allowed) -> None:
    """Raise ValueError unless ``value`` is one of ``allowed``."""
    if value not in allowed:
        raise ValueError(f"unknown {name} {value!r}; allowed: {', '.join(map(repr, allowed))}")


def positive_int(name: str, value, *, allow_none: bool = False) -> None:
    """Raise ValueError (TypeError for a non-integer) unless ``value`` is an integer >= 1."""
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise TypeError(f"{name} must be an int >= 1; got {value!r} of type {type(value).__name__}")
    if value < 1:
        raise ValueError(f"{name} must be a positive integer; got {value!r}")


FLOAT_DTYPES = ("float32", "float64")


def float_dtype(name: str, dtype):
    """The NumPy dtype of ``dtype`` (None: JAX's default float), or ValueError unless it is
    float32 or float64."""
    if dtype is None:
        return np.dtype(jax.numpy.asarray(0.0).dtype)
    try:
        dt = np.dtype(dtype)
    except TypeError:
        dt = None
    if dt is None or dt.name not in FLOAT_DTYPES:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, FLOAT_DTYPES))}; got {dtype!r}")
    return dt


def shape(name: str, value, expected: tuple) -> None:
    """Raise ValueError unless ``value`` has the shape ``expected``."""
    got = np.shape(value)
    if got != tuple(expected):
        raise ValueError(f"{name} must have shape {tuple(expected)}; got {got}")


def mesh_axis(mesh, axis: str | None) -> str:
    """The axis of a :class:`jax.sharding.Mesh` named ``axis``, or (None) its only axis."""
    names = tuple(mesh.axis_names)
    if axis is None:
        if len(names) != 1:
            raise ValueError(f"axis must name one of the mesh's axes {names} when the mesh has more than one; got None")
        axis = names[0]
    if axis not in names:
        raise ValueError(f"axis must be one of the mesh's axes {names}; got {axis!r}")
    return axis

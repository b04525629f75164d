"""Progress bars for long solves, fed from compiled code by ``jax.debug.callback``.

A solver compiled with ``progress=True`` calls :func:`update` on the host once per compiled
chunk (relaxation: every ``chunk`` iterations with the residual; Verlet: every checkpoint chunk
of steps). :func:`bar` opens a tqdm bar (terminal or notebook, ``tqdm.auto``) that those calls
advance; with no open bar the calls do nothing. Progress is a static option: off by default in
library calls (and so invisible to ``jax.grad``/``jax.vmap`` users), on by default in the CLI
when stderr is a terminal or in a notebook, never when ``CI`` is set. Everything else is
reported through :mod:`logging` (logger ``"gpd_jax"``).
"""

from __future__ import annotations

import logging
import os
import sys
import time
from contextlib import contextmanager

import numpy as np

log = logging.getLogger("gpd_jax")

_OPEN: list = []  # the bars open on the host, innermost last


def wanted(progress) -> bool:
    """Resolve a ``progress`` option: True/False as given; "auto" (or None): on in a terminal
    or a notebook, off when stderr is not a TTY or the environment variable ``CI`` is set."""
    if progress is None or progress == "auto":
        if os.environ.get("CI"):
            return False
        return "ipykernel" in sys.modules or bool(getattr(sys.stderr, "isatty", lambda: False)())
    if not isinstance(progress, bool):
        raise TypeError(f"progress must be True, False or 'auto'; got {progress!r}")
    return progress


@contextmanager
def bar(desc: str, *, total: int | None = None, unit: str = "it", enabled=True):
    """Open a progress bar for the solves inside the ``with`` block (yields None if disabled)."""
    if not wanted(enabled):
        yield None
        return
    from tqdm.auto import tqdm

    b = tqdm(total=total, desc=desc, unit=unit, dynamic_ncols=True, mininterval=0.2, leave=True)
    b.start_time = time.perf_counter()
    _OPEN.append(b)
    try:
        yield b
    finally:
        _OPEN.remove(b)
        b.close()


def update(count, residual=None) -> None:
    """Host callback: set the innermost open bar to ``count`` iterations (with ``residual``).
    Batched (vmapped) values report their largest entry."""
    if not _OPEN:
        return
    b = _OPEN[-1]
    n = int(np.max(np.asarray(count)))
    if residual is not None:
        b.set_postfix_str(f"residual {float(np.max(np.asarray(residual))):.3e}", refresh=False)
    b.update(max(n - b.n, 0))

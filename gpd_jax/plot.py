"""matplotlib figures of particle fields and studies; every function returns the figure."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np


def compare_fields(x, gpd_values, fem_values, *, label="u_y [m]", title=None):
    """GPD beside FEM beside their difference, as particle scatter plots."""
    x = np.asarray(x)
    a, b = np.asarray(gpd_values), np.asarray(fem_values)
    fig, axes = plt.subplots(1, 3, figsize=(13, 4), constrained_layout=True)
    lo, hi = min(a.min(), b.min()), max(a.max(), b.max())
    extent = np.ptp(x, axis=0)
    spacing = np.sqrt(extent[0] * extent[1] / len(x))
    size = (260.0 * spacing / extent.max()) ** 2 * 1.6  # marker area [pt²] that tiles the cloud
    for ax, values, name in ((axes[0], a, "GPD"), (axes[1], b, "FEM")):
        sc = ax.scatter(x[:, 0], x[:, 1], c=values, s=size, vmin=lo, vmax=hi, cmap="viridis", marker="s", linewidths=0)
        ax.set_title(f"{name}: {label}")
        fig.colorbar(sc, ax=ax)
    err = a - b
    lim = np.abs(err).max() or 1.0
    sc = axes[2].scatter(x[:, 0], x[:, 1], c=err, s=size, cmap="RdBu_r", vmin=-lim, vmax=lim, marker="s", linewidths=0)
    axes[2].set_title("GPD − FEM")
    fig.colorbar(sc, ax=axes[2])
    for ax in axes:
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    if title:
        fig.suptitle(title)
    return fig


def convergence(horizons, errors, *, labels, title="Error against FEM as the horizon shrinks"):
    """log-log error against horizon δ for several series (lists of equal length)."""
    fig, ax = plt.subplots(figsize=(6, 4.5), constrained_layout=True)
    for d, e, lab in zip(horizons, errors, labels):
        ax.loglog(np.asarray(d) * 1e3, np.asarray(e) * 100, "o-", label=lab)
    ax.set_xlabel("horizon δ [mm]")
    ax.set_ylabel("relative L2 error of u [%]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ax.set_title(title)
    return fig


def loss_curve(loss, grad_norm=None, *, title="Calibration"):
    """Misfit (and gradient norm, on a second axis) against optimiser step, log scale."""
    fig, ax = plt.subplots(figsize=(6, 4.5), constrained_layout=True)
    steps = np.arange(len(loss))
    ax.semilogy(steps, loss, "o-", color="C0", label="misfit")
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("misfit Σ|u − u_ref|² / Σ|u_ref|²", color="C0")
    if grad_norm is not None:
        ax2 = ax.twinx()
        ax2.semilogy(steps, grad_norm, "s--", color="C1", label="gradient norm")
        ax2.set_ylabel("gradient norm", color="C1")
    ax.grid(True, which="both", alpha=0.3)
    ax.set_title(title)
    return fig

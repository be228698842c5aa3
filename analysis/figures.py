"""Figures 9 and 10 of Endo et al. (2008) from a run directory (matplotlib, Agg, PNG files).

Fig. 9: accumulated reward per trial with its 20-trial running average (one lane, and all lanes).
Fig. 10: the learned policy mean mu(x) over the (roll rate, pitch rate) grid, grey scale, from a
policy snapshot (.npz with grid_roll, grid_pitch, mu_grid written by the engine).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from analysis.rundata import RUNNING, running_mean
from cpgjax.policy import latest_snapshot, read_npz


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


TRIAL_LABEL = "trial (number)"
RETURN_LABEL = "accumulated reward (dimensionless)"


def _curve(ax, rows, title, label_size=None):
    """One lane's accumulated reward per trial, its running mean and its falls, axes labelled."""
    tr = np.array([r["trial"] for r in rows])
    ret = np.array([r["return"] for r in rows])
    fell = np.array([r["fell"] for r in rows], bool)
    ax.plot(tr, ret, ".", ms=2, color="0.6", label="accumulated reward")
    if fell.any():
        ax.plot(tr[fell], ret[fell], "x", ms=3, color="tab:red", label="fell")
    if len(rows):
        ax.plot(tr, running_mean(ret), "-", color="k", lw=1.2, label=f"{RUNNING}-trial mean")
    ax.set_title(title, fontsize=8)
    ax.set_xlabel(TRIAL_LABEL, fontsize=label_size)
    ax.set_ylabel(RETURN_LABEL, fontsize=label_size)


def fig9(run: dict, lane: int, path: Path) -> Path:
    """Accumulated reward per trial of one lane, with its running average."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ln = run["sweep"]["lanes"][lane]
    _curve(ax, run["trials"][lane], f"lane {lane}: {ln['experiment']} (seed {ln['seed']})")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def fig9_lanes(run: dict, path: Path) -> Path:
    """Fig. 9 for every lane, small multiples."""
    plt = _plt()
    lanes = run["sweep"]["lanes"]
    n = len(lanes)
    cols = min(n, 6)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.4 * cols, 1.9 * rows), squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    for ln, ax in zip(lanes, axes.ravel()):
        _curve(ax, run["trials"][ln["lane"]], f"{ln['lane']}: {ln['experiment']}", label_size=5)
        ax.tick_params(labelsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def fig10(run_dir: Path, lane: int, path: Path):
    """Grey-scale policy mean over (roll rate, pitch rate); (path, description) or None."""
    src, what = latest_snapshot(run_dir, lane)
    if src is None:
        return None
    z = read_npz(src, "policy snapshot")
    roll, pitch, mu, n_trial = z["grid_roll"], z["grid_pitch"], z["mu_grid"], int(z["trial"])
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.6, 3.8))
    im = ax.pcolormesh(roll, pitch, mu.T, cmap="gray", shading="auto")
    fig.colorbar(im, ax=ax, label="policy mean mu (dimensionless; a5 before eq 15)")
    ax.set_xlabel("roll rate (rad/s)")
    ax.set_ylabel("pitch rate (rad/s)")
    ax.set_title(f"lane {lane}, {what} after {n_trial} trials", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path), f"{what} after {n_trial} trials"

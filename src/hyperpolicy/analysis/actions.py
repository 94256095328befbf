"""Joint action correlations over a deterministic rollout (thesis Fig. 6.10).

>>> res = analyze_actions("runs/mm_s0", "robot.xml", steps=500)
>>> plot_action_correlation(res["matrix"], res["joint_names"], "actions.png")

The matrix is the Pearson correlation between every pair of actuated joints' actions, (K, K), over
the T steps of the rollout (only real actuator slots; the padded slots are left out), labelled by
joint name.

A joint whose action is constant over the rollout (e.g. saturated at ±1 the whole time) has no
defined correlation: its whole row and column, diagonal included, are NaN -- drawn grey in the
heatmap and written as ``null`` in the JSON. Everywhere else the matrix equals ``np.corrcoef`` of the
actions' columns, with an exact 1 on the diagonal.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from hyperpolicy.analysis.rollout import rollout
from hyperpolicy.utils.io import atomic_path, atomic_write_json


def constant_columns(actions: np.ndarray, rtol: float = 1e-9) -> np.ndarray:
    """(K,) bool: columns of (T, K) ``actions`` whose std is 0 up to ``rtol`` x (1 + |mean|)."""
    a = np.asarray(actions, np.float64)
    return a.std(0) <= rtol * (1.0 + np.abs(a.mean(0)))


def action_correlation(actions: np.ndarray) -> np.ndarray:
    """Pearson correlation matrix (K, K) of the columns of ``actions`` (T, K); NaN for constant columns."""
    a = np.asarray(actions, np.float64)
    if a.ndim != 2:
        raise ValueError(f"actions: expected (T, K), got shape {a.shape}")
    T, K = a.shape
    if T < 2:
        raise ValueError(f"actions: need at least 2 steps to correlate, got {T}")
    c = a - a.mean(0)  # (T, K)
    std = np.sqrt((c * c).mean(0))  # (K,)
    const = constant_columns(a)
    safe = np.where(const, 1.0, std)
    z = c / safe  # (T, K) standardised
    corr = np.clip(z.T @ z / T, -1.0, 1.0)  # (K, K)
    np.fill_diagonal(corr, 1.0)
    corr[const, :] = np.nan
    corr[:, const] = np.nan
    return corr


def analyze_actions(run, robot: str | os.PathLike, steps: int = 500, *, task: str | None = None,
                    seed: int = 0) -> dict[str, Any]:
    """Deterministic rollout of ``steps`` steps, then :func:`action_correlation` of its joint actions.

    Returns {"joint_names" (K,), "matrix" (K, K), "actions" (T, K), "constant_joints", "returns"}.
    """
    res = rollout(run, robot, steps, task=task, deterministic=True, render=False, seed=seed)
    acts = res["joint_actions"]
    if acts.shape[1] == 0:
        raise ValueError(f"{robot}: the robot has no actuated joints")
    const = constant_columns(acts)
    return {
        "joint_names": res["joint_names"],
        "matrix": action_correlation(acts),
        "actions": acts,
        "constant_joints": [n for n, c in zip(res["joint_names"], const) if c],
        "returns": res["returns"],
    }


def correlation_json(names: list[str], matrix: np.ndarray, **extra) -> dict[str, Any]:
    """JSON-ready dict: {"joint_names", "matrix" (nested lists, NaN -> null), "constant_joints", **extra}."""
    rows = [[None if not np.isfinite(v) else float(v) for v in row] for row in np.asarray(matrix)]
    const = [n for n, row in zip(names, rows) if all(v is None for v in row)]
    return {**extra, "joint_names": list(names), "matrix": rows, "constant_joints": const}


def write_correlation_json(path: str | Path, names: list[str], matrix: np.ndarray, **extra) -> None:
    atomic_write_json(path, correlation_json(names, matrix, **extra))


def plot_action_correlation(matrix: np.ndarray, names: list[str], out: str | Path, title: str | None = None,
                            annotate: bool | None = None) -> Path:
    """Heatmap of a correlation matrix: diverging colormap over [-1, 1], NaN grey; writes PNG ``out``.

    ``annotate`` writes each value in its cell (default: when there are at most 16 joints).
    """
    import matplotlib
    from matplotlib.figure import Figure

    m = np.asarray(matrix, np.float64)
    K = len(names)
    if m.shape != (K, K):
        raise ValueError(f"matrix: expected ({K}, {K}) for {K} joint names, got {m.shape}")
    annotate = K <= 16 if annotate is None else annotate
    cmap = matplotlib.colormaps["RdBu_r"].with_extremes(bad="0.75")  # NaN grey: correlation undefined
    side = max(4.0, 0.45 * K + 2.0)
    fig = Figure(figsize=(side + 1.0, side), layout="constrained")
    ax = fig.add_subplot()
    im = ax.imshow(np.ma.masked_invalid(m), cmap=cmap, vmin=-1.0, vmax=1.0, interpolation="nearest")
    ax.set_xticks(range(K), names, rotation=90, fontsize="small")
    ax.set_yticks(range(K), names, fontsize="small")
    if annotate:
        for i in range(K):
            for j in range(K):
                v = m[i, j]
                text = "n/a" if not np.isfinite(v) else f"{v:.2f}"
                color = "white" if np.isfinite(v) and abs(v) > 0.6 else "black"
                ax.text(j, i, text, ha="center", va="center", fontsize=6, color=color)
    fig.colorbar(im, ax=ax, label="Pearson correlation (grey: constant action)")
    ax.set_title(title or "joint action correlation")
    with atomic_path(out, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    return Path(out)

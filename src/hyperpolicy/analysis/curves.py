"""Learning curves from ``RUN/metrics.jsonl``: mean ± std over seeds on a common x grid.

>>> groups = {"modumorph fa=on hn=on": [Path("runs/mm_s0"), Path("runs/mm_s1")], "mlp": [Path("runs/mlp_s0")]}
>>> curves = plot_curves(groups, "curves.png", metric="mean_return", x="global_step")

Aggregation (:func:`aggregate`), per label:

1. each run's ``(x, y)`` rows with a non-finite x or y are dropped (``mean_return`` is NaN in
   iterations where no episode finished), then the optional trailing moving average is applied;
2. the grid is the union of the runs' x values (the iteration steps themselves when seeds share a
   schedule), or ``max_points`` evenly spaced points when that union is larger;
3. each run is linearly interpolated onto the grid *inside its own x range only* (never
   extrapolated), so a seed that stopped early simply stops contributing;
4. at each grid point: mean and population std (``ddof=0``, as ``np.std``) over the covering seeds,
   and their number ``n``.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hyperpolicy.runs.layout import METRICS, RunDir
from hyperpolicy.utils.io import atomic_path

METRICS_FILE = METRICS


class MetricsError(ValueError):
    """A missing, empty or corrupt ``metrics.jsonl`` / ``config.json``; the message names the file."""


def metrics_path(run: str | Path) -> Path:
    """``RUN/metrics.jsonl`` for a run directory, or the path itself for a ``.jsonl`` file."""
    run = Path(run)
    return run if run.suffix == ".jsonl" else run / METRICS_FILE


def read_metrics(run: str | Path) -> dict[str, np.ndarray]:
    """Columns of a run's ``metrics.jsonl``: {key: (N,) float64}, one entry per logged iteration.

    Numbers and booleans become floats; a key missing from a row (or ``null``) is NaN there; keys that
    hold non-numeric values are left out. Raises :class:`MetricsError` naming the file (and line) when
    it is missing, empty, or has a line that is not a JSON object (e.g. truncated by a crash).
    """
    path = metrics_path(run)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise MetricsError(f"{path}: no such file (is {path.parent} a training run?)") from None
    except (OSError, UnicodeDecodeError) as e:
        raise MetricsError(f"{path}: unreadable ({e})") from e
    rows: list[dict] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)  # accepts the NaN that the trainer writes for mean_return
        except json.JSONDecodeError as e:
            raise MetricsError(f"{path}:{lineno}: corrupt or truncated row ({e.msg} at column {e.colno})") from None
        if not isinstance(row, dict):
            raise MetricsError(f"{path}:{lineno}: expected a JSON object per line, got {type(row).__name__}")
        rows.append(row)
    if not rows:
        raise MetricsError(f"{path}: no rows")
    keys: dict[str, None] = {}
    for row in rows:
        keys.update(dict.fromkeys(row))
    out = {}
    for k in keys:
        values = [row.get(k) for row in rows]
        if all(v is None or isinstance(v, (int, float)) for v in values):  # bool is an int
            out[k] = np.array([math.nan if v is None else float(v) for v in values], np.float64)
    return out


def run_label(run: str | Path) -> str:
    """Default legend label from ``RUN/config.json``: the policy name, plus ``fa=on|off hn=on|off``
    for ModuMorph (read from the resolved ``policy_config``, else the overrides; defaults on)."""
    path = RunDir(run).config_path
    try:
        raw = json.loads(path.read_text())
        policy = raw["policy"]
    except FileNotFoundError:
        raise MetricsError(f"{path}: no such file (needed for the default label; pass --labels)") from None
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as e:
        raise MetricsError(f"{path}: invalid run config ({type(e).__name__}: {e})") from e
    if policy != "modumorph":
        return str(policy)
    flags = {**(raw.get("policy_overrides") or {}), **(raw.get("policy_config") or {})}
    onoff = {f: "on" if flags.get(f, True) else "off" for f in ("fa", "hn")}
    return f"modumorph fa={onoff['fa']} hn={onoff['hn']}"


def group_runs(runs: Sequence[str | Path], labels: Sequence[str] | None = None) -> dict[str, list[Path]]:
    """{label: [run, ...]} in first-seen order; runs with the same label are seeds to pool."""
    runs = [Path(r) for r in runs]
    if labels is None:
        labels = [run_label(r) for r in runs]
    elif len(labels) != len(runs):
        raise ValueError(f"labels: got {len(labels)} labels for {len(runs)} runs (give one label per run)")
    groups: dict[str, list[Path]] = {}
    for label, run in zip(labels, runs):
        groups.setdefault(label, []).append(run)
    return groups


def smooth(y: np.ndarray, k: int) -> np.ndarray:
    """Trailing moving average over the last ``k`` values (fewer at the start). ``k=1``: unchanged."""
    if k < 1:
        raise ValueError(f"smooth: window must be >= 1, got {k}")
    y = np.asarray(y, np.float64)
    if k == 1 or y.size == 0:
        return y.copy()
    c = np.concatenate([[0.0], np.cumsum(y)])
    idx = np.arange(1, y.size + 1)
    lo = np.maximum(idx - k, 0)
    return (c[idx] - c[lo]) / (idx - lo)


@dataclass
class Curve:
    """A pooled learning curve on grid ``x``; ``n`` = seeds covering each grid point."""

    x: np.ndarray  # (G,)
    mean: np.ndarray  # (G,)
    std: np.ndarray  # (G,)  population std over seeds (ddof=0)
    n: np.ndarray  # (G,) int
    runs: list[Path]


def _valid_xy(x: np.ndarray, y: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    order = np.argsort(x, kind="stable")
    return x[order], smooth(y[order], k)


def aggregate(curves: Sequence[tuple[np.ndarray, np.ndarray]], smooth_k: int = 1, max_points: int = 1000,
              runs: Sequence[Path] | None = None) -> Curve:
    """Pool per-seed curves ``[(x (N_i,), y (N_i,)), ...]`` into mean ± std (see the module docstring).

    Seeds with no finite point are ignored; with none left the curve is empty (G = 0).
    """
    pairs = [_valid_xy(np.asarray(x, np.float64), np.asarray(y, np.float64), smooth_k) for x, y in curves]
    pairs = [(x, y) for x, y in pairs if x.size]
    if not pairs:
        empty = np.zeros(0)
        return Curve(empty, empty, empty, np.zeros(0, int), list(runs or []))
    grid = np.unique(np.concatenate([x for x, _ in pairs]))
    if grid.size > max_points:
        grid = np.linspace(grid[0], grid[-1], max_points)
    ys = np.full((len(pairs), grid.size), np.nan)  # (seeds, G)
    for i, (x, y) in enumerate(pairs):
        inside = (grid >= x[0]) & (grid <= x[-1])
        ys[i, inside] = np.interp(grid[inside], x, y)
    n = np.isfinite(ys).sum(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # grid points no seed covers cannot occur, but be safe
        mean = np.nanmean(ys, 0)
        std = np.nanstd(ys, 0)
    return Curve(grid, mean, std, n, list(runs or []))


def load_curve(runs: Sequence[Path], metric: str = "mean_return", x: str = "global_step",
               smooth_k: int = 1) -> Curve:
    """Read ``metric`` against ``x`` from every run and :func:`aggregate` them."""
    pairs = []
    for run in runs:
        cols = read_metrics(run)
        for key in (x, metric):
            if key not in cols:
                raise MetricsError(f"{metrics_path(run)}: no numeric column {key!r}; has {', '.join(cols)}")
        if not np.isfinite(cols[metric]).any():
            warnings.warn(f"{metrics_path(run)}: {metric!r} is never finite; run left out", stacklevel=2)
        pairs.append((cols[x], cols[metric]))
    return aggregate(pairs, smooth_k=smooth_k, runs=runs)


def plot_curves(groups: dict[str, list[Path]], out: str | Path, metric: str = "mean_return",
                x: str = "global_step", title: str | None = None, smooth: int = 1) -> dict[str, Curve]:
    """Draw one mean ± std band per label and write ``out`` (PNG, atomically). Returns the curves.

    ``groups`` maps a legend label to the runs (seeds) pooled under it. Raises :class:`MetricsError`
    for a missing/corrupt ``metrics.jsonl`` (naming it) or when no run has a finite value of ``metric``.
    """
    from matplotlib.figure import Figure

    if not groups:
        raise ValueError("plot_curves: no runs given")
    curves = {label: load_curve(runs, metric, x, smooth) for label, runs in groups.items()}
    if all(c.x.size == 0 for c in curves.values()):
        files = ", ".join(str(metrics_path(r)) for runs in groups.values() for r in runs)
        raise MetricsError(f"{files}: no finite values of {metric!r} to plot")
    fig = Figure(figsize=(7, 4.5), layout="constrained")
    ax = fig.add_subplot()
    for label, c in curves.items():
        seeds = len(c.runs)
        if c.x.size == 0:
            ax.plot([], [], label=f"{label} (no data)")
            continue
        (line,) = ax.plot(c.x, c.mean, label=f"{label} (n={seeds})" if seeds > 1 else label)
        ax.fill_between(c.x, c.mean - c.std, c.mean + c.std, color=line.get_color(), alpha=0.2, linewidth=0)
    ax.set_xlabel(x)
    ax.set_ylabel(metric + (f" (smoothed, k={smooth})" if smooth > 1 else ""))
    ax.set_title(title or f"{metric} (mean ± std over seeds)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    with atomic_path(out, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    return curves

"""Training curves from TensorBoard events: episode return and mean |TD error| per run, smoothed like
TensorBoard (EMA 0.9 over the logged points), put on a common env-step grid and drawn as the mean with a
min-max band over seeds (the paper's Fig. 7-10). `mavland sweep` draws its curves with `plot_curves`;
`tools/reproduction_report.py` adds the trajectory figures. A run without the scalars is a ValueError."""

from __future__ import annotations

import functools
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

__all__ = ["TAGS", "load_scalars", "ema", "band", "plot_curves"]

TAGS = {"return": "charts/episode_return", "td_error": "losses/td_error", "episodes": "charts/episodes"}


@functools.cache
def _accumulator(run_dir: Path):
    """Events of one run. A resumed run restarts at its checkpoint's step; TensorBoard's purge
    drops the events logged between that checkpoint and the kill, which the run really lost."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    return acc


def load_scalars(run_dir: Path, tag: str) -> tuple[np.ndarray, np.ndarray]:
    acc = _accumulator(run_dir)
    if tag not in acc.Tags().get("scalars", []):
        raise ValueError(f"{run_dir}: no TensorBoard scalar {tag!r}; is this a `mavland train` run directory?")
    ev = acc.Scalars(tag)
    # a resumed run may log a step twice: keep the last value per step
    by_step = {e.step: e.value for e in ev}
    steps = np.array(sorted(by_step), dtype=float)
    return steps, np.array([by_step[s] for s in steps], dtype=float)


def ema(y: np.ndarray, weight: float = 0.9) -> np.ndarray:
    out, last = np.empty_like(y), y[0] if len(y) else 0.0
    for i, v in enumerate(y):
        last = weight * last + (1 - weight) * v
        out[i] = last
    return out


def band(runs: list[Path], tag: str, grid: np.ndarray) -> np.ndarray:
    rows = []
    for r in runs:
        x, y = load_scalars(r, tag)
        rows.append(np.interp(grid, x, ema(y), left=np.nan, right=np.nan))
    return np.array(rows)


COLOURS = ["tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange"]


def plot_curves(groups: dict[str, list[Path]], out: Path) -> dict:
    summary: dict = {}
    for key, ylabel, fname in (("return", "episode return (eq. 8, unscaled)", "fig7_8_return.png"),
                               ("td_error", "mean |TD error| per update", "fig9_10_td_error.png")):
        xs = [load_scalars(r, TAGS[key])[0] for runs in groups.values() for r in runs]
        grid = np.linspace(max(x.min() for x in xs), min(x.max() for x in xs), 200)
        fig, ax = plt.subplots(figsize=(7, 4))
        for (label, runs), colour in zip(groups.items(), COLOURS):
            if not runs:
                continue
            m = band(runs, TAGS[key], grid)
            mean = np.nanmean(m, axis=0)
            ax.plot(grid, mean, color=colour, label=f"{label}, {len(runs)} seeds")
            ax.fill_between(grid, np.nanmin(m, axis=0), np.nanmax(m, axis=0), color=colour, alpha=0.2)
            tail = m[:, -20:]
            summary.setdefault(key, {})[label] = {
                "seeds": len(runs),
                "final_mean": float(np.nanmean(tail)),
                "final_min_seed": float(np.nanmin(np.nanmean(tail, axis=1))),
                "final_max_seed": float(np.nanmax(np.nanmean(tail, axis=1))),
                "env_steps": float(grid[-1]),
            }
        ax.set_xlabel("environment steps")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend()
        ax.set_title("mean over seeds, band = min..max (EMA 0.9 smoothing)")
        fig.tight_layout()
        fig.savefig(out / fname, dpi=110)
        plt.close(fig)
    return summary

"""Atlas figures of a campaign: where each design keeps the vehicle, and how well it tracks.

From the rows of ``results.csv``, over the campaign's first two axes that vary: with two axes a
map per design of the fraction of flights completed (``atlas_success.png``) and of the pitch
RMSE of the completed ones (``atlas_rmse_theta.png``); with one axis the same as curves, one
per design; with none, bars per design. Random axes are binned (ten bins), grid axes keep their
values; other axes (and draws) are averaged over.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .campaign_spec import CampaignSpec
from .output import pyplot, save_figure

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["atlas_figures", "atlas_grid"]

_BINS = 10


def _varying_axes(spec: CampaignSpec) -> list[str]:
    grid = [name for name, values in spec.axes.items() if len(values) > 1]
    return (grid + list(spec.random))[:2]


def _levels(spec: CampaignSpec, rows: Sequence[Mapping[str, str]], axis: str
            ) -> tuple[list[str], np.ndarray]:
    """Tick labels of ``axis`` and the level index of each row."""
    raw = [row[axis] for row in rows]
    if axis in spec.axes:
        # results.csv holds each value as its exact text (repr of a float, str otherwise).
        values = spec.axes[axis]
        position = {repr(v) if isinstance(v, float) else str(v): i for i, v in enumerate(values)}
        return [_short(v) for v in values], np.array([position[v] for v in raw])
    try:
        numbers = np.array([float(v) for v in raw])
    except ValueError:  # a random choice of strings
        labels = sorted(set(raw))
        return labels, np.array([labels.index(v) for v in raw])
    lo, hi = float(numbers.min()), float(numbers.max())
    edges = np.linspace(lo, hi if hi > lo else lo + 1.0, _BINS + 1)
    index = np.clip(np.searchsorted(edges, numbers, side="right") - 1, 0, _BINS - 1)
    centres = 0.5 * (edges[:-1] + edges[1:])
    return [f"{c:.3g}" for c in centres], index


def _short(value: object) -> str:
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def atlas_grid(spec: CampaignSpec, rows: Sequence[Mapping[str, str]], design: str,
               column: str, axes: Sequence[str]) -> tuple[np.ndarray, list[list[str]]]:
    """The mean of ``column`` per cell of ``axes`` for ``design`` (NaN where no flight), and
    the tick labels. ``column == "completed"`` gives the fraction completed; an RMSE column is
    averaged over the completed flights only."""
    chosen = [row for row in rows if row["design"] == design]
    labels, index = [], []
    for axis in axes:
        names, idx = _levels(spec, chosen, axis)
        labels.append(names)
        index.append(idx)
    shape = tuple(len(names) for names in labels) or (1,)
    total, count = np.zeros(shape), np.zeros(shape)
    for i, row in enumerate(chosen):
        completed = row["completed"] == "True"
        if column == "completed":
            value = float(completed)
        else:
            if not completed or row[column] in ("", "nan"):
                continue
            value = float(row[column])
        cell = tuple(int(ix[i]) for ix in index) or (0,)
        total[cell] += value
        count[cell] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan), labels


def atlas_figures(spec: CampaignSpec, rows: Sequence[Mapping[str, str]], out_dir: Path
                  ) -> list[Path]:
    """Write the atlas figures of ``rows`` into ``out_dir``; return their paths."""
    if not rows:
        return []
    axes = _varying_axes(spec)
    written = []
    for column, title, unit in (("completed", "flights completed", "fraction"),
                                ("rmse_theta", "pitch RMSE of completed flights", "rad")):
        if len(axes) == 2:
            fig = _maps(spec, rows, column, axes, title, unit)
        else:
            fig = _curves(spec, rows, column, axes, title, unit)
        written.append(save_figure(fig, out_dir / f"atlas_{column}.png"))
        pyplot().close(fig)
    return written


def _maps(spec: CampaignSpec, rows: Sequence[Mapping[str, str]], column: str,
          axes: Sequence[str], title: str, unit: str) -> Figure:
    n = len(spec.designs)
    cols = min(n, 4)
    nrows = -(-n // cols)
    plt = pyplot()
    fig, grid = plt.subplots(nrows, cols, figsize=(3.6 * cols, 3.2 * nrows), squeeze=False,
                             constrained_layout=True)
    vmax = 1.0 if column == "completed" else None
    values = {d: atlas_grid(spec, rows, d, column, axes) for d in spec.designs}
    if vmax is None:
        finite = [v[np.isfinite(v)] for v, _ in values.values()]
        finite = [f for f in finite if f.size]
        vmax = float(max(f.max() for f in finite)) if finite else 1.0
    image = None
    for k, design in enumerate(spec.designs):
        ax = grid[k // cols][k % cols]
        data, labels = values[design]
        image = ax.imshow(data.T, origin="lower", aspect="auto", vmin=0.0, vmax=vmax,
                          cmap="viridis" if column == "completed" else "magma_r")
        ax.set_xticks(range(len(labels[0])), labels[0], rotation=45, fontsize=7)
        ax.set_yticks(range(len(labels[1])), labels[1], fontsize=7)
        ax.set_xlabel(axes[0])
        ax.set_ylabel(axes[1])
        ax.set_title(design, fontsize=9)
    for k in range(n, nrows * cols):
        grid[k // cols][k % cols].axis("off")
    if image is not None:
        fig.colorbar(image, ax=grid, shrink=0.8, label=f"{title} ({unit})")
    fig.suptitle(f"{spec.base}: {title}")
    return fig


def _curves(spec: CampaignSpec, rows: Sequence[Mapping[str, str]], column: str,
            axes: Sequence[str], title: str, unit: str) -> Figure:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.0), constrained_layout=True)
    for design in spec.designs:
        data, labels = atlas_grid(spec, rows, design, column, axes)
        if axes:
            ax.plot(range(len(labels[0])), data, marker="o", label=design)
        else:
            ax.bar(design, float(data.reshape(-1)[0]))
    if not axes:  # one bar per design: long labels ("NSMCA/qp-osqp") slanted, not overlapping
        ax.set_xticks(range(len(spec.designs)), spec.designs, rotation=30, ha="right",
                      rotation_mode="anchor", fontsize=8)
    if axes:
        _, labels = atlas_grid(spec, rows, spec.designs[0], column, axes)
        ax.set_xticks(range(len(labels[0])), labels[0], rotation=45)
        ax.set_xlabel(axes[0])
        ax.legend(fontsize=8)
    ax.set_ylabel(f"{title} ({unit})")
    ax.set_title(spec.base)
    ax.grid(alpha=0.3)
    return fig

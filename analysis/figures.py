"""The report's figures: Fig. 3's visit maps and fitness-over-evaluations curves (matplotlib)."""

from __future__ import annotations

import functools
import io
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from PIL import Image

from world_server.arena import Arena, CellGrid

if TYPE_CHECKING:
    import matplotlib.pyplot as plt

PALETTE = 128  # colours of a saved figure: line art needs few, and the file is 2-3x smaller


@functools.cache
def _pyplot():
    """matplotlib's pyplot on the Agg backend, imported on the first figure: it takes ~1 s to
    import, and every `python -m experiments` command (the launcher's too) imports this module."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot

    return matplotlib.pyplot


def save(fig: plt.Figure, path: Path, *, dpi: int) -> None:
    """Write `fig` as a PNG of at most `PALETTE` colours (reports are kept in repositories:
    docs/results holds dozens of them), and close it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    _pyplot().close(fig)
    quantize(Image.open(buf)).save(path, format="PNG", optimize=True)


def quantize(image: Image.Image) -> Image.Image:
    return image.convert("RGB").quantize(colors=PALETTE, method=Image.Quantize.MEDIANCUT)


def _walls(ax: plt.Axes, arena: Arena) -> None:
    for x1, y1, x2, y2 in arena.walls:
        ax.plot([x1, x2], [y1, y2], color="black", linewidth=1.2)
    x0, y0, x1, y1 = arena.bounds
    ax.set_xlim(x0 - 2, x1 + 2)
    ax.set_ylim(y1 + 2, y0 - 2)  # y axis down, as the maze files
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def visit_maps(
    path: Path,
    arena: Arena,
    grid: CellGrid,
    maps: dict[str, dict[str, np.ndarray]],
    *,
    level: int,
    fitnesses: list[str],
) -> None:
    """The paper's Fig. 3 layout: one column per fitness, best-100 (top) and all (bottom);
    a cell is drawn when the pooled visit count over the runs is at least `level`."""
    fig, axes = _pyplot().subplots(
        2, len(fitnesses), figsize=(3.1 * len(fitnesses), 6.6), squeeze=False
    )
    extent = (
        grid.origin[0],
        grid.origin[0] + grid.cols * grid.side_units,
        grid.origin[1] + grid.rows * grid.side_units,
        grid.origin[1],
    )
    for col, fit in enumerate(fitnesses):
        for row, sel in enumerate(("best100", "all")):
            ax = axes[row, col]
            counts = maps[sel][fit].reshape(grid.rows, grid.cols)
            shown = np.where((counts >= level) & grid.inside, 1.0, np.nan)
            ax.imshow(
                shown,
                extent=extent,
                origin="upper",
                cmap="autumn",
                vmin=0,
                vmax=1.5,
                interpolation="nearest",
            )
            _walls(ax, arena)
            if row == 0:
                ax.set_title(fit.capitalize(), fontsize=11)
            if col == 0:
                ax.set_ylabel("100 best" if sel == "best100" else "all individuals")
    fig.suptitle(
        f"{arena.name} arena: cells visited {level} times or more, pooled over runs "
        f"(cell side {grid.side_units:g})",
        fontsize=11,
    )
    fig.tight_layout()
    save(fig, path, dpi=130)


def fitness_curves(path: Path, arena_name: str, curves: dict[str, np.ndarray]) -> None:
    """Median and quartiles over runs of the fitness of each evaluation (rolling mean of 20)."""
    fits = list(curves)
    fig, axes = _pyplot().subplots(1, len(fits), figsize=(3.4 * len(fits), 3.0), squeeze=False)
    for ax, fit in zip(axes[0], fits, strict=True):
        values = curves[fit]  # (runs, evaluations)
        window = max(1, min(20, values.shape[1] // 10))
        kernel = np.ones(window) / window
        smooth = np.array([np.convolve(v, kernel, mode="valid") for v in values])
        x = np.arange(smooth.shape[1]) + window // 2
        q1, med, q3 = np.percentile(smooth, [25, 50, 75], axis=0)
        ax.fill_between(x, q1, q3, alpha=0.3, color="tab:blue", linewidth=0)
        ax.plot(x, med, color="tab:blue", linewidth=1.2)
        ax.set_title(fit.capitalize(), fontsize=10)
        ax.set_xlabel("evaluation")
    axes[0, 0].set_ylabel("fitness (median, quartiles)")
    fig.suptitle(f"{arena_name} arena: fitness over evaluations", fontsize=11)
    fig.tight_layout()
    save(fig, path, dpi=120)


def by_variant(
    path: Path,
    arena_name: str,
    fitnesses: list[str],
    values: dict[str, dict[str, list[float]]],
    paper: dict[str, tuple[float, float] | None],
) -> None:
    """p(2) of all individuals by variant, one panel per fitness: a box per variant over its
    runs, the paper's mean (dashed) and standard deviation (band)."""
    names = list(values)
    cols = len(fitnesses) if len(names) <= 6 else min(2, len(fitnesses))  # many: 2 x 2 panels
    rows = -(-len(fitnesses) // cols)
    fig, axes = _pyplot().subplots(
        rows, cols, figsize=(cols * (0.38 * len(names) + 0.9) + 0.6, 3.4 * rows + 0.3),
        squeeze=False, sharey=True,
    )  # fmt: skip
    for ax in axes.ravel()[len(fitnesses) :]:
        ax.set_visible(False)
    for ax, fit in zip(axes.ravel(), fitnesses, strict=False):
        data = [values[n].get(fit, []) for n in names]
        ax.boxplot(data, widths=0.6, showfliers=True, medianprops={"color": "tab:blue"})
        ref = paper.get(fit)
        if ref is not None:
            ax.axhspan(ref[0] - ref[1], ref[0] + ref[1], color="tab:orange", alpha=0.15, lw=0)
            ax.axhline(ref[0], color="tab:orange", linestyle="--", linewidth=1.2)
        ax.set_xticks(range(1, len(names) + 1), names, rotation=70, fontsize=7)
        ax.set_title(fit.capitalize(), fontsize=10)
    for row in axes:
        row[0].set_ylabel("p(2), all individuals (%)")
    fig.suptitle(f"{arena_name} arena: p(2) of all individuals by variant (paper: orange)",
                 fontsize=11)  # fmt: skip
    fig.tight_layout()
    save(fig, path, dpi=130)

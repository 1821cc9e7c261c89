"""The figures of claims 7 and 8, each a pure function of the results (docs/experiments.md).

``memory.png``          each closed-loop model's step response, with the exponential
                        memory of the same lag that the laws use.
``phase_tracker.png``   the tracker's phase map: the measured MSD ratio of SSR in its
                        loop over its memory and noise / speed, the feedback law's
                        help/hurt boundary drawn over it, one panel per feed and window.
``phase_attention.png`` the same for the attention models over the noise level and the
                        speed (one column per model).
``diagnostic.png``      the stream diagnostic's predicted best window and ratio against
                        SSR applied post hoc to the same streams.

They follow the conventions of :mod:`figstyle` (fonts, legends, ticks), which
:func:`write_law_figures` checks when it saves them (:func:`figstyle.write_all`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.colors import TwoSlopeNorm
from matplotlib.figure import Figure
from matplotlib.transforms import Bbox

from grassmann_ssr import theory
from studykit import figstyle
from sweep.law_claims import KSTAR_TOL_8, RATIO_TOL_8, PhasePoint
from sweep.vocab import TRACKER_GAMMA

if TYPE_CHECKING:
    from sweep.plan import SweepConfig

__all__ = ["diagnostic", "memory", "phase_attention", "phase_tracker", "write_law_figures"]

FONT = 9  # the smallest font at the saved size
_LOOP_MARKERS = {"open": "o", "tracker": "s", "attention-overwrite": "^", "attention-gated": "D"}
_CMAP = "RdBu_r"  # blue: SSR lowers the MSD, red: it raises it


@figstyle.styled
def memory(mem: Mapping[tuple[str, float | None], dict], cfg: SweepConfig) -> Figure | None:
    """Step responses and their lag-matched exponentials, one line per model.

    Left: the fraction of the step followed. Right: what is still missing,
    ``1 - r_t``, on a log scale, where an exponential memory is a straight line
    (dotted: ``beta^(t+1)`` with the lag-matched beta), so the departure of a
    nonlinear model from its effective memory is visible. ``cfg`` gives the
    step (``memory_step``).
    """
    if not mem:
        return None
    fig, axes = figstyle.subplots(1, 2, figsize=(11.5, 4.6))
    t_max = 40
    for (loop, gamma), m in sorted(mem.items(), key=lambda kv: (kv[0][0], kv[0][1] or 0.0)):
        resp = m["response"][: t_max + 1]
        t = np.arange(resp.size)
        label = loop if gamma is None else f"{loop}, gamma = {gamma:g}"
        label += f" (beta = {m['memory']:.3f})"
        (line,) = axes[0].plot(t, resp, lw=1.6, label=label)
        missing = np.abs(1.0 - resp)
        axes[1].semilogy(t, np.where(missing > 0, missing, np.nan), lw=1.6,
                         color=line.get_color())
        axes[1].semilogy(t, m["memory"] ** (t + 1), ls=":", lw=1.4, color=line.get_color())
    axes[0].axhline(1.0, color="grey", lw=0.8)
    axes[0].set_ylabel("fraction of the step followed, r_t", fontsize=FONT)
    axes[1].set_ylabel("still missing, 1 - r_t (dotted: beta^(t+1))", fontsize=FONT)
    axes[1].set_ylim(1e-4, 1.2)
    for ax in axes:
        ax.set_xlim(0, t_max)
        ax.set_xlabel(f"frames after a {cfg.memory_step:g} rad step of the truth", fontsize=FONT)
    figstyle.figure_legend(fig, source=axes[0], ncols=3)
    fig.suptitle("Memory of the closed-loop models: step responses and the exponential "
                 f"memory of equal lag (tracker without gamma: its default, {TRACKER_GAMMA:g})",
                 fontsize=FONT + 1)
    return fig


def _panels(points: Sequence[PhasePoint]) -> list[tuple[str, int]]:
    return sorted({(p.feed, p.window) for p in points}, key=lambda fk: (fk[0] != "raw", fk[1]))


def _annotate(ax, x: float, y: float, p: PhasePoint) -> None:
    ax.annotate(f"{p.measured.value:.2g}\n({p.predicted:.2g})", (x, y), fontsize=FONT,
                ha="center", va="center", xytext=(0, -25), textcoords="offset points")


def _scatter(ax, xs, ys, pts, norm):
    vals = [math.log2(p.measured.value) for p in pts]
    sc = ax.scatter(xs, ys, c=vals, cmap=_CMAP, norm=norm, s=260, marker="s",
                    edgecolors=["k" if p.regime else "0.6" for p in pts], linewidths=1.2)
    for x, y, p in zip(xs, ys, pts, strict=True):
        _annotate(ax, x, y, p)
    return sc


def _norm(points: Sequence[PhasePoint]) -> TwoSlopeNorm:
    # Ratios from 1/8 to 8 get distinct colours; beyond, the colour saturates (the
    # number printed in the cell says how far).
    vals = [abs(math.log2(p.measured.value)) for p in points if p.measured.value > 0]
    lim = min(3.0, max(1.0, max(vals, default=1.0)))
    return TwoSlopeNorm(vcenter=0.0, vmin=-lim, vmax=lim)


def _grid_axes(n_panels: int, row_height: float, width: float, rows: int = 1):
    """A figure of ``rows`` rows of panels, two panels per row at most."""
    cols = min(2, n_panels)
    per_row = -(-n_panels // cols)
    return figstyle.subplots(rows * per_row, cols, figsize=(width, row_height * rows * per_row),
                             squeeze=False)


@figstyle.styled
def phase_tracker(points: Sequence[PhasePoint]) -> Figure | None:
    """The tracker's phase map with the predicted boundary, one panel per (feed, k)."""
    pts = [p for p in points if p.study == "phase" and p.loop == "tracker"]
    if not pts:
        return None
    panels = _panels(pts)
    norm = _norm(pts)
    fig, axes = _grid_axes(len(panels), 4.0, 11.0)
    n, r = pts[0].n, pts[0].r
    s = r * (n - r)
    sc = None
    for ax, (feed, k) in zip(axes.ravel(), panels, strict=False):
        sub = [p for p in pts if p.feed == feed and p.window == k]
        xs = [p.memory for p in sub]
        ys = [p.sigma / p.speed for p in sub]
        sc = _scatter(ax, xs, ys, sub, norm)
        # The boundary (sigma/v)* of the feedback law, in terms of the noise the law
        # uses: sigma_eff^2 s / v^2 > threshold^2 s, i.e. sigma/v > threshold * sigma /
        # sigma_eff (the tracker's sigma_eff includes the token noise, the same in
        # every cell of this study).
        ratio_eff = sub[0].sigma / math.sqrt(sub[0].noise / s)
        grid = np.linspace(0.0, 0.95, 96)
        bound = [theory.help_threshold(k, n, r, feed=feed, memory=b, placement="feedback")
                 * ratio_eff for b in grid]
        ax.plot(grid, bound, "k--", lw=1.2)
        ax.set_yscale("log")
        ax.set_xlim(-0.05, 1.0)
        ax.set_ylim(min(ys) / 3.5, max(ys) * 2.5)
        figstyle.plain_ticks(ax.yaxis, ys)
        ax.set_xlabel("model memory beta (from its step response)", fontsize=FONT)
        ax.set_ylabel("drift noise / speed, sigma / v", fontsize=FONT)
        ax.set_title(f"SSR {feed} feed, k = {k}", fontsize=FONT + 1)
    for ax in axes.ravel()[len(panels):]:
        ax.set_visible(False)
    cb = fig.colorbar(sc, ax=list(axes.ravel()), fraction=0.03, pad=0.02, extend="both")
    cb.set_label("log2 of the measured MSD ratio to none", fontsize=FONT)
    fig.suptitle("Tracker with SSR in its loop: measured MSD ratio (predicted by the feedback "
                 "law).\nAbove the dashed line the law says SSR helps; grey edge: outside the "
                 "linearised regime (docs/theory.md)", fontsize=FONT + 1)
    return fig


#: The attention map's numbers: larger than :data:`FONT`, since the figure is shown at page
#: width (two panels side by side, about 0.7 of its saved size).
CELL_FONT = 11
#: Where a cell's numbers may go, tried in this order: (direction of the offset from the
#: square, horizontal and vertical alignment); the offset clears the square's half side.
_CELL_PLACES = (((0, -1), "center", "top"), ((1, 0), "left", "center"),
                ((-1, 0), "right", "center"), ((0, 1), "center", "bottom"))
_SQUARE_PT2 = 260  # the squares' area (scatter's s, points^2)


def _cell_boxes(ax, xs, ys) -> list:
    """The squares of ``ax`` as display boxes (pixels), with a margin of 2 pt."""
    half = (math.sqrt(_SQUARE_PT2) / 2 + 2) * ax.figure.dpi / 72
    centres = ax.transData.transform(np.column_stack([xs, ys]))
    return [Bbox.from_extents(cx - half, cy - half, cx + half, cy + half) for cx, cy in centres]


def _hits(points: np.ndarray, box) -> bool:
    x, y = points[:, 0], points[:, 1]
    return bool(np.any((x >= box.x0) & (x <= box.x1) & (y >= box.y0) & (y <= box.y1)))


def _place_cell_labels(fig: Figure, cells: Sequence[tuple]) -> None:
    """Put each cell's numbers next to its square where nothing else is drawn.

    ``cells`` holds ``(ax, xs, ys, pts, (v, boundary))`` per panel. A label goes
    below its square unless that spot touches the panel's dashed boundary, another
    square, a label placed before or the panel's edge; then right, left, above.
    """
    labels = []
    for ax, xs, ys, pts, _ in cells:
        labels.append([ax.annotate(f"{p.measured.value:.2g}\n({p.predicted:.2g})", (x, y),
                                   fontsize=CELL_FONT, textcoords="offset points",
                                   xytext=(0, 0)) for x, y, p in zip(xs, ys, pts, strict=True)])
        for text in labels[-1]:
            text.set_in_layout(False)  # the panels keep their size whatever the placement
    fig.draw_without_rendering()  # the final layout: display positions hold from here
    renderer = fig.canvas.get_renderer()
    gap = math.sqrt(_SQUARE_PT2) / 2 + 3  # points from the square's centre
    for (ax, xs, ys, _pts, (v, bound)), texts in zip(cells, labels, strict=True):
        dense_v = np.geomspace(v[0], v[-1], 400)
        # The boundary is straight in the panel's log-log coordinates.
        dense_bound = np.exp(np.interp(np.log(dense_v), np.log(v), np.log(bound)))
        line = ax.transData.transform(np.column_stack([dense_v, dense_bound]))
        squares = _cell_boxes(ax, xs, ys)
        frame = ax.get_window_extent(renderer)
        taken = []
        for i, text in enumerate(texts):
            others = [b for j, b in enumerate(squares) if j != i]
            for (dx, dy), ha, va in _CELL_PLACES:
                text.set(position=(dx * gap, dy * gap), ha=ha, va=va)
                box = text.get_window_extent(renderer).padded(2 * fig.dpi / 72)
                if not (_hits(line, box) or any(box.overlaps(b) for b in [*others, *taken])
                        or not (frame.contains(box.x0, box.y0)
                                and frame.contains(box.x1, box.y1))):
                    break
            else:  # nowhere free: below, the line drawn through it on a white ground
                text.set(position=(0, -gap), ha="center", va="top",
                         bbox={"fc": "white", "ec": "none", "pad": 1})
                box = text.get_window_extent(renderer)
            taken.append(box)


@figstyle.styled
def phase_attention(points: Sequence[PhasePoint]) -> Figure | None:
    """The attention models' maps over speed and noise, the boundary sigma = t* v.

    One column per model, one row per (feed, k): two panels side by side, so that the
    numbers stay readable where the figure is shown at page width.
    """
    pts = [p for p in points if p.study == "phase" and p.loop.startswith("attention")]
    if not pts:
        return None
    loops = list(dict.fromkeys(p.loop for p in pts))
    panels = _panels(pts)
    norm = _norm(pts)
    fig, axes = figstyle.subplots(len(panels), len(loops),
                                  figsize=(3.7 * len(loops) + 1.2, 3.0 * len(panels) + 0.8),
                                  squeeze=False)
    sc = None
    cells = []
    for col, loop in enumerate(loops):
        for ax, (feed, k) in zip(axes[:, col], panels, strict=True):
            sub = [p for p in pts if p.loop == loop and p.feed == feed and p.window == k]
            xs = [p.speed for p in sub]
            ys = [p.sigma for p in sub]
            vals = [math.log2(p.measured.value) for p in sub]
            sc = ax.scatter(xs, ys, c=vals, cmap=_CMAP, norm=norm, s=_SQUARE_PT2, marker="s",
                            edgecolors=["k" if p.regime else "0.6" for p in sub],
                            linewidths=1.2)
            beta = sub[0].memory
            t = theory.help_threshold(k, sub[0].n, sub[0].r, feed=feed, memory=beta,
                                      placement="feedback")
            # in the law's noise: sigma_eff / v > t; sigma_eff is calibrated per cell, so the
            # line is drawn at the median sigma / sigma_eff of the panel's cells
            t *= float(np.median([p.sigma / math.sqrt(p.noise / (p.r * (p.n - p.r)))
                                  for p in sub if p.noise > 0] or [1.0]))
            v = np.geomspace(min(xs) / 3, max(xs) * 3, 20)
            ax.plot(v, t * v, "k--", lw=1.2)
            cells.append((ax, xs, ys, sub, (v, t * v)))
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlim(min(xs) / 3, max(xs) * 3)
            ax.set_ylim(min(ys) / 3, max(ys) * 4)
            figstyle.plain_ticks(ax.xaxis, xs)
            figstyle.plain_ticks(ax.yaxis, ys)
            ax.set_xlabel("speed v (rad / frame)")
            ax.set_ylabel("drift noise sigma (rad)")
            ax.set_title(f"{loop.replace('attention-', '')} (beta = {beta:.2f}): SSR {feed}, "
                         f"k = {k}")
    cb = fig.colorbar(sc, ax=list(axes.ravel()), fraction=0.04, pad=0.03, extend="both")
    cb.set_label("log2 of the measured MSD ratio to none")
    fig.suptitle("Attention models with SSR in their loop (columns: overwrite, gated)\n"
                 "Measured MSD ratio (predicted). Above the dashed line the law says SSR helps\n"
                 "(an effective, lag-matched memory; the noise calibrated on the run without SSR)")
    _place_cell_labels(fig, cells)
    return fig


@figstyle.styled
def diagnostic(data: Sequence[dict]) -> Figure | None:
    """Predicted against measured best window and ratio, per loop and feed."""
    if not data:
        return None
    fig, axes = figstyle.subplots(1, 2, figsize=(11.5, 4.9))
    for d in data:
        mk = _LOOP_MARKERS.get(d["loop"], "o")
        color = "tab:blue" if d["feed"] == "raw" else "tab:orange"
        face = color if d["identifiable"] else "none"
        if math.isfinite(d["k_predicted"]):
            axes[0].scatter(d["k_measured"], d["k_predicted"], marker=mk, s=46, c=face,
                            edgecolors=color, linewidths=1.2)
        if math.isfinite(d["ratio_measured"]):
            axes[1].scatter(d["ratio_measured"], d["ratio_predicted"], marker=mk, s=46, c=face,
                            edgecolors=color, linewidths=1.2)
    for ax, tol, name in ((axes[0], KSTAR_TOL_8, "best window k*"),
                          (axes[1], RATIO_TOL_8, "MSD ratio to none")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        lo, hi = ax.get_xlim()
        lo, hi = min(lo, ax.get_ylim()[0]), max(hi, ax.get_ylim()[1])
        g = np.geomspace(lo, hi, 10)
        ax.plot(g, g, "k-", lw=0.8)
        ax.fill_between(g, g * (1 - tol), g * (1 + tol), color="0.85", zorder=0)
        ax.set_xlim(lo, hi)
        ax.set_ylim(lo, hi)
        ax.set_xlabel(f"measured {name} (SSR post hoc, against the truth)", fontsize=FONT)
        ax.set_ylabel(f"predicted {name} (from the stream alone)", fontsize=FONT)
    handles = [figstyle.proxy(marker=m, ls="", color="k", mfc="none", label=lp)
               for lp, m in _LOOP_MARKERS.items() if any(d["loop"] == lp for d in data)]
    handles += [figstyle.proxy(marker="o", ls="", color=c, label=f"{f} feed")
                for f, c in (("raw", "tab:blue"), ("corrected", "tab:orange"))]
    handles += [figstyle.proxy(marker="o", ls="", color="k", mfc="none",
                               label="hollow: not identifiable")]
    handles.append(figstyle.swatch("0.85", label="the claim's tolerance"))
    figstyle.figure_legend(fig, handles=handles, ncols=4)
    axes[0].set_title(f"Best window (tolerance {100 * KSTAR_TOL_8:g} %)", fontsize=FONT + 1)
    axes[1].set_title(f"Ratio at the predicted window (tolerance {100 * RATIO_TOL_8:g} %)",
                      fontsize=FONT + 1)
    fig.suptitle("The stream diagnostic against SSR applied post hoc", fontsize=FONT + 1)
    return fig


def write_law_figures(cfg: SweepConfig, mem: Mapping[tuple[str, float | None], dict],
                      points: Sequence[PhasePoint], ddata: Sequence[dict],
                      figdir: Path) -> list[str]:
    """Draw the figures of claims 7 and 8 into ``figdir`` (PNG, atomic); their file names.

    One at a time, in the order of summary.md (:func:`figstyle.write_all`).
    """
    return figstyle.write_all(figdir, [
        ("memory.png", lambda: memory(mem, cfg)),
        ("phase_tracker.png", lambda: phase_tracker(points)),
        ("phase_attention.png", lambda: phase_attention(points)),
        ("diagnostic.png", lambda: diagnostic(ddata)),
    ])

"""The figures of claims 9 and 10: one per loop, MSD against lag with the theory's curves.

``frontier_<loop>.png`` (``-`` written ``_``): the loop's memory grid (the
measured exponential frontier), every SSR variant, FuseAlpha, the
convex-frontier ramp and the alpha-beta filter at their measured lag and MSD
over the tail, with the exponential frontier ``v^2 (L^2 + q / (2 L + 1))``
(T10), the convex frontier ``v^2 (L^2 + q N*(L))`` (T11) and the alpha-beta
filter's law (T13; in a model's loop, through T4). Right panel: the region
around the best-tuned memory, where the bound ``B(q)`` lives.

They follow :mod:`figstyle`'s conventions, which :func:`write_frontier_figures`
checks when it saves them.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from grassmann_ssr import frontier
from studykit import figstyle
from sweep.frontier_claims import FrontierLoop, FrontierPoint, loop_filter

__all__ = ["frontier_figure", "write_frontier_figures"]

FONT = 9
#: Marker and colour per kind of point; SSR by affinity (filled: raw feed, hollow: corrected).
_SSR_STYLE = {"dot": ("o", "tab:blue", 9.0), "softmax": ("s", "tab:cyan", 7.0),
              "cosine": ("v", "tab:purple", 5.5), "projection": ("D", "tab:green", 4.0),
              "lsr": ("P", "tab:red", 7.0)}
_OTHER_STYLE = {"fuse": ("^", "tab:orange", 8.0), "ramp": ("h", "tab:brown", 10.0),
                "alphabeta": ("*", "black", 13.0)}


def _draw_point(ax, p: FrontierPoint, v2: float) -> None:
    if p.kind == "ssr":
        mk, color, size = _SSR_STYLE.get(p.affinity, ("o", "grey", 7.0))
    else:
        mk, color, size = _OTHER_STYLE[p.kind]
    face = color if (p.kind != "ssr" or p.feed == "raw") else "none"
    ax.plot([p.lag], [p.msd / v2], ls="", marker=mk, ms=size, mfc=face, mec=color, mew=1.3,
            zorder=3, label="_point")


def _panel(ax, fl: FrontierLoop, ab_gains: tuple[float, float], lags: np.ndarray) -> None:
    v2 = fl.speed**2
    q = fl.q
    ax.plot(lags, lags**2 + q / (2 * lags + 1), color="0.35", lw=1.4,
            label="exponential frontier L^2 + q/(2L+1) (T10)")
    ax.plot(lags, lags**2 + q * frontier.convex_frontier(lags), color="tab:brown", lw=1.2,
            ls="--", label="convex frontier L^2 + q N*(L) (T11)")
    if fl.point("alphabeta") is not None:  # the law where the filter ran (bases only)
        g = loop_filter(fl, frontier.alpha_beta_filter(*ab_gains))
        ax.plot([g.lag], [g.lag**2 + q * g.noise_gain], ls="", marker="*", ms=17, mfc="none",
                mec="tab:red", mew=1.2, zorder=2.5, label="alpha-beta law (T13)")
    mem = [p for p in fl.memory if p.lag >= 0]
    ax.plot([p.lag for p in mem], [p.msd / v2 for p in mem], color="black", lw=1.0,
            marker="o", ms=5, mfc="white", zorder=3,
            label="the model's memory swept (measured)")
    for p in fl.others:
        _draw_point(ax, p, v2)
    ax.set_xlabel("measured lag L (frames)", fontsize=FONT)


@figstyle.styled
def frontier_figure(fl: FrontierLoop, ab_gains: tuple[float, float]) -> Figure:
    """One loop's frontier: every point, and a close-up of the best-tuned memory's region."""
    fig, axes = figstyle.subplots(1, 2, figsize=(11.5, 5.2))
    v2 = fl.speed**2
    pts = [*fl.memory, *fl.others]
    top = max(p.lag for p in pts)
    _panel(axes[0], fl, ab_gains, np.linspace(0.0, 1.05 * top, 400))
    axes[0].set_yscale("log")
    axes[0].set_ylabel("MSD over the tail / v^2 (frames^2)", fontsize=FONT)
    axes[0].set_title("every regularizer", fontsize=FONT + 1)
    # The close-up: lags up to twice the best-tuned memory's, MSD up to 1.6 times its.
    best = fl.best.msd / v2
    hi_l = max(2.5 * max(fl.best.lag, 1.0), 4.0)
    _panel(axes[1], fl, ab_gains, np.linspace(0.0, hi_l, 300))
    inside = [p.msd / v2 for p in pts if p.lag <= hi_l]
    axes[1].set_xlim(-0.3, hi_l)
    lo = min([*inside, best])
    axes[1].set_ylim(0.8 * lo if lo < 0.5 * best else 0.0, 1.6 * best)
    bound = frontier.convex_bound(fl.q)
    axes[1].axhline(bound * best, color="tab:brown", lw=0.9, ls=":",
                    label="B(q) x the best-tuned memory (T12)")
    axes[1].set_title(f"close-up: q = {fl.q:.3g}, B(q) = {bound:.3f}", fontsize=FONT + 1)
    handles = [figstyle.proxy(color="0.35", lw=1.4, label="exponential frontier (T10)"),
               figstyle.proxy(color="tab:brown", lw=1.2, ls="--",
                              label="convex frontier (T11)"),
               figstyle.proxy(color="tab:brown", lw=0.9, ls=":",
                              label="B(q) x best-tuned memory (T12)"),
               figstyle.proxy(color="black", lw=1.0, marker="o", ms=5, mfc="white",
                              label="model memory swept (measured)")]
    kinds = {p.kind for p in fl.others}
    if "alphabeta" in kinds:
        handles.insert(3, figstyle.proxy(ls="", marker="*", ms=14, mfc="none", mec="tab:red",
                                         label="alpha-beta law (T13)"))
    for kind, label in (("fuse", "FuseAlpha"),
                        ("ramp", "ramp (the open loop's convex optimum)"),
                        ("alphabeta", "alpha-beta filter")):
        if kind in kinds:
            mk, color, size = _OTHER_STYLE[kind]
            handles.append(figstyle.proxy(ls="", marker=mk, ms=size, color=color, label=label))
    for aff in dict.fromkeys(p.affinity for p in fl.others if p.kind == "ssr"):
        mk, color, size = _SSR_STYLE.get(aff, ("o", "grey", 7.0))
        handles.append(figstyle.proxy(ls="", marker=mk, ms=size, color=color,
                                      label=f"SSR {aff}"))
    handles.append(figstyle.proxy(ls="", marker="o", ms=7, mfc="none", mec="0.3",
                                  label="hollow SSR: corrected feed"))
    figstyle.own_styles(fig)
    figstyle.figure_legend(fig, handles=handles, ncols=4)
    fig.suptitle(f"The frontier, {fl.loop}: MSD against measured lag on smooth motion with "
                 f"i.i.d. drift (SSR at k = 8)", fontsize=FONT + 1)
    return fig


def write_frontier_figures(fdata: Sequence[FrontierLoop], ab_gains: tuple[float, float],
                           figdir: Path) -> list[str]:
    """Draw one figure per loop into ``figdir`` (PNG, atomic); their file names."""
    return figstyle.write_all(figdir, [
        (f"frontier_{fl.loop.replace('-', '_')}.png",
         lambda fl=fl: frontier_figure(fl, ab_gains)) for fl in fdata])

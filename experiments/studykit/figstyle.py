"""The figure conventions of the experiments: readable at 100 %, legends off the data.

Every figure of ``experiments/`` follows them, and :func:`save` checks them
before it writes a file:

Fonts
    No text smaller than :data:`MIN_FONT_PT` (9 pt) at the saved size: the
    sizes of :data:`RC` (ticks and legends 9 pt, labels 10 pt, titles 10.5 pt);
    draw under :func:`style` (or decorate the figure function with
    :func:`styled`) and pass no smaller ``fontsize``.
Legends
    Ask for them with :func:`legend` (one axes) or :func:`figure_legend` (one
    legend for all panels, below them); :func:`save` puts an axes legend in a
    corner of the axes where it covers no data (lines, markers, bands, bars,
    images, text), else outside the axes on the right.
Coinciding curves
    Lines that lie on one another at the drawn scale are restyled by
    :func:`save`: the later one dashed, with hollow, larger markers (sparse
    ones on a curve drawn without), so that both stay visible; where they
    coincide exactly, its legend entry says so.
Tick labels
    Every panel keeps its own tick labels (no hidden labels of shared axes:
    the scales of two panels may differ); log axes read 0.5, 1, 2 rather than
    5x10^-1.
Files
    :func:`save` writes the PNG through a temporary file and an atomic rename:
    a figure on disk is always whole; :func:`write_all` draws and saves a
    list of figures one at a time.

Figures use constrained layout (:func:`subplots`), which makes room for
legends and colour bars outside the axes.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only, never a window; before pyplot is imported
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import Collection, LineCollection
from matplotlib.figure import Figure
from matplotlib.legend import Legend
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.path import Path as MplPath
from matplotlib.text import Text
from matplotlib.ticker import FormatStrFormatter, FuncFormatter, NullLocator
from matplotlib.transforms import Bbox

__all__ = [
    "DPI",
    "MIN_FONT_PT",
    "RC",
    "figure_legend",
    "fixed_ticks",
    "legend",
    "lines_by_label",
    "own_styles",
    "plain_ticks",
    "proxy",
    "save",
    "style",
    "styled",
    "subplots",
    "swatch",
    "write_all",
]

#: The smallest font a saved figure may have, in points at its saved size.
MIN_FONT_PT = 9.0
#: Resolution of the saved PNGs: a 10-inch figure is 1100 pixels wide.
DPI = 110
RC: dict[str, Any] = {
    "font.size": 10,
    "axes.titlesize": 10.5,
    "axes.labelsize": 10,
    "xtick.labelsize": 9,
    "ytick.labelsize": 9,
    "legend.fontsize": 9,
    "legend.title_fontsize": 9,
    "figure.titlesize": 11,
    "legend.framealpha": 0.9,
    "savefig.dpi": DPI,
}
#: Candidate spots of an axes legend, in the order tried.
CORNERS = ("upper right", "upper left", "lower left", "lower right", "upper center",
           "lower center", "center right", "center left")
#: Lines closer than this (pixels, at 90 % of their points) count as lying on one another.
COINCIDE_PX = 2.5


@contextmanager
def style() -> Iterator[None]:
    """matplotlib's settings for the block: :data:`RC`."""
    with plt.rc_context(RC):
        yield


def styled(draw: Callable[..., Any]) -> Callable[..., Any]:
    """Decorate a figure function so that it draws under :func:`style`."""

    @functools.wraps(draw)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with style():
            return draw(*args, **kwargs)

    return wrapper


def subplots(nrows: int = 1, ncols: int = 1, **kwargs: Any) -> tuple[Figure, Any]:
    """``plt.subplots`` with constrained layout, under :func:`style`."""
    with style():
        return plt.subplots(nrows, ncols, layout="constrained", **kwargs)


def legend(ax: Axes, handles: Sequence[Any] | None = None,
           labels: Sequence[str] | None = None, **kwargs: Any) -> None:
    """Ask for a legend of ``ax``: :func:`save` draws it in an empty corner or outside.

    ``handles`` and ``labels`` default to the labelled artists of ``ax``, read
    when the figure is saved (after any restyling of coinciding lines).
    ``kwargs`` go to :meth:`matplotlib.axes.Axes.legend` (``ncols``,
    ``title``, ...), not ``loc``.
    """
    ax._figstyle_legend = (handles, labels, kwargs)  # type: ignore[attr-defined]


def figure_legend(fig: Figure, handles: Sequence[Any] | None = None,
                  labels: Sequence[str] | None = None, *, source: Axes | None = None,
                  **kwargs: Any) -> None:
    """Ask for one legend below all panels of ``fig`` (for series every panel shares).

    ``handles``/``labels`` default to those of ``source`` (the first axes),
    read when the figure is saved; ``ncols`` (default 3) is the most columns,
    fewer where they would not fit the figure's width.
    """
    fig._figstyle_legend = (handles, labels, source, kwargs)  # type: ignore[attr-defined]


def lines_by_label(axes: Any) -> list[Any]:
    """The lines of all ``axes`` (an array or a sequence of Axes), one per label, first seen.

    What :func:`figure_legend` takes when the panels draw overlapping sets of
    series and the legend must name each once.
    """
    handles: dict[str, Any] = {}
    for ax in np.ravel(axes):
        for line in ax.get_lines():
            handles.setdefault(line.get_label(), line)
    return list(handles.values())


# --------------------------------------------------------------------------- what covers what


def _dense(xy: np.ndarray, step: float = 2.0) -> np.ndarray:
    """The points of a polyline, with extra points so that none is ``step`` px from the next."""
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    if len(xy) < 2:
        return xy
    seg = np.diff(xy, axis=0)
    n = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / step).astype(int))
    t = np.concatenate([np.arange(k) / k for k in n])
    start = np.repeat(xy[:-1], n, axis=0)
    return np.vstack([start + np.repeat(seg, n, axis=0) * t[:, None], xy[-1:]])


def _inside(points: np.ndarray, box: Bbox) -> bool:
    if points.size == 0:
        return False
    x, y = points[:, 0], points[:, 1]
    return bool(np.any((x >= box.x0) & (x <= box.x1) & (y >= box.y0) & (y <= box.y1)))


def _line_hits(line: Line2D, box: Bbox) -> bool:
    xy = line.get_transform().transform(line.get_xydata())
    pad = 0.0
    if line.get_marker() not in (None, "", " ", "None", "none"):
        pad = line.get_markersize() * line.figure.dpi / 72.0 / 2.0
        if _inside(xy, box.padded(pad)):
            return True
    if line.get_linestyle() in ("None", "none", "", " "):
        return False
    return _inside(_dense(xy), box)


def _path_hits(path: MplPath, box: Bbox, filled: bool) -> bool:
    verts = path.vertices
    if len(verts) == 0:
        return False
    if _inside(_dense(verts), box):
        return True
    if filled:
        corners = [(box.x0, box.y0), (box.x1, box.y1), (box.x0, box.y1), (box.x1, box.y0),
                   ((box.x0 + box.x1) / 2, (box.y0 + box.y1) / 2)]
        return any(path.contains_point(c) for c in corners)
    return False


def _collection_hits(coll: Collection, box: Bbox) -> bool:
    filled = not isinstance(coll, LineCollection) and len(coll.get_facecolor()) > 0
    transform = coll.get_transform()
    offsets = coll.get_offsets()
    if len(offsets) and not coll.get_offset_transform().contains_branch(transform):
        # Markers drawn at offsets (a scatter): the offsets are what they cover.
        pts = coll.get_offset_transform().transform(offsets)
        return _inside(pts, box.padded(6.0))
    return any(_path_hits(transform.transform_path(p), box, filled) for p in coll.get_paths())


def _covers(ax: Axes, box: Bbox, renderer: Any) -> bool:
    """Whether the box (display pixels) lies over anything drawn in ``ax``."""
    for line in ax.get_lines():
        if line.get_visible() and _line_hits(line, box):
            return True
    for coll in ax.collections:
        if coll.get_visible() and _collection_hits(coll, box):
            return True
    for patch in ax.patches:
        if patch.get_visible() and patch.get_window_extent(renderer).overlaps(box):
            return True
    for art in [*ax.images, *ax.texts]:
        if art.get_visible() and art.get_window_extent(renderer).overlaps(box):
            return True
    return False


# --------------------------------------------------------------------------- restyling


def _same_curve(a: Line2D, b: Line2D) -> tuple[bool, bool]:
    """(lie on one another at the drawn scale, coincide to the pixel) for two lines."""
    xa, xb = np.asarray(a.get_xdata(), float), np.asarray(b.get_xdata(), float)
    if xa.shape != xb.shape or len(xa) < 2 or not np.allclose(xa, xb, equal_nan=True):
        return False, False
    pa = a.get_transform().transform(a.get_xydata())
    pb = b.get_transform().transform(b.get_xydata())
    ok = np.all(np.isfinite(pa), axis=1) & np.all(np.isfinite(pb), axis=1)
    if not ok.any():
        return False, False
    dist = np.hypot(*(pa[ok] - pb[ok]).T)
    return bool(np.percentile(dist, 90) < COINCIDE_PX), bool(dist.max() < 0.5)


def _restyle(fig: Figure) -> None:
    """Make lines that lie on one another both visible, the same way in every panel.

    A pair is judged in each axes where both are drawn (by label); the later
    line of a pair that coincides anywhere is dashed and gets hollow, larger
    markers (sparse ones on a curve that had none) in every axes, and where
    the pair coincides to the pixel in every axes its label says so.
    """
    close: dict[tuple[str, str], bool] = {}
    for ax in fig.axes:
        lines = [ln for ln in ax.get_lines() if not ln.get_label().startswith("_")]
        for i, a in enumerate(lines):
            for b in lines[i + 1 :]:
                near, exact = _same_curve(a, b)
                pair = (a.get_label(), b.get_label())
                if near:
                    close[pair] = close.get(pair, True) and exact
                elif pair in close:
                    close[pair] = False
    for (first, later), exact in close.items():
        for ax in fig.axes:
            for ln in ax.get_lines():
                if ln.get_label() != later:
                    continue
                ln.set_linestyle((0, (4, 3)))
                if ln.get_marker() in (None, "", " ", "None", "none"):
                    # A long curve without markers gets sparse hollow ones: a dash pattern
                    # alone is lost where the other curve is dashed too.
                    ln.set_marker("o")
                    ln.set_markevery(max(1, len(ln.get_xdata()) // 15))
                    ln.set_markersize(6.0 / 1.6)
                ln.set_markerfacecolor("none")
                ln.set_markeredgewidth(1.4)
                ln.set_markersize(ln.get_markersize() * 1.6)
                ln.set_zorder(max(ln.get_zorder(), 2.5))
                if exact:
                    ln.set_label(f"{later} (coincides with {first})")


def _mantissa(x: float) -> float:
    return x / 10 ** math.floor(math.log10(x) + 1e-12)


def _plain_log(ax: Axes) -> None:
    """Log axes labelled 0.5, 1, 2 (the decades, and the 2x and 5x ticks between them).

    Where that leaves fewer than two labels (a range narrower than about a
    factor of 2.5), every minor tick is labelled.
    """

    def minor(axis: Any) -> FuncFormatter:
        def fmt(x: float, _pos: int) -> str:
            if x <= 0:
                return ""
            lo, hi = sorted(axis.get_view_interval())
            grid = [m * 10.0**e for e in range(math.floor(math.log10(max(lo, 1e-300))),
                                               math.ceil(math.log10(max(hi, 1e-300))) + 1)
                    for m in (1, 2, 5)]
            few = sum(lo <= g <= hi for g in grid) < 2
            keep = few or min(abs(_mantissa(x) - 2), abs(_mantissa(x) - 5)) < 1e-6
            return f"{x:g}" if keep else ""

        return FuncFormatter(fmt)

    for axis, scale in ((ax.xaxis, ax.get_xscale()), (ax.yaxis, ax.get_yscale())):
        if scale == "log" and not getattr(axis, "_figstyle_fixed_ticks", False):
            axis.set_major_formatter(FormatStrFormatter("%g"))
            axis.set_minor_formatter(minor(axis))


def fixed_ticks(axis: Any) -> None:
    """Keep an axis' own tick labels (set with ``set_ticks``) through :func:`save`."""
    axis._figstyle_fixed_ticks = True


def plain_ticks(axis: Any, values: Iterable[float]) -> None:
    """Ticks at the distinct ``values`` only, labelled ``%g``, kept through :func:`save`.

    For an axis whose data sit at a few grid values (e.g. the noise / speed
    ratios of a study): no minor ticks, one label per value.
    """
    ticks = sorted(set(values))
    axis.set_ticks(ticks, [f"{t:g}" for t in ticks])
    axis.set_minor_locator(NullLocator())
    fixed_ticks(axis)


# --------------------------------------------------------------------------- saving


def _entries(handles: Any, labels: Any, source: Axes) -> tuple[list, list]:
    """The legend's handles and labels: the source axes' by default, else the handles' own."""
    if handles is None:
        return source.get_legend_handles_labels()
    return list(handles), [h.get_label() for h in handles] if labels is None else list(labels)


def _place(ax: Axes, handles: Any, labels: Any, kwargs: dict, renderer: Any) -> Legend:
    handles, labels = _entries(handles, labels, ax)
    leg = ax.legend(handles, labels, loc=CORNERS[0], **kwargs)
    for loc in CORNERS:
        leg.set_loc(loc)
        if not _covers(ax, leg.get_window_extent(renderer).padded(3.0), renderer):
            return leg
    leg.remove()
    leg = ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.02, 1.0),
                    borderaxespad=0.0, **kwargs)
    leg._figstyle_outside = True  # type: ignore[attr-defined]
    return leg


def _figure_legend(fig: Figure, handles: Any, labels: Any, source: Axes | None, kwargs: dict,
                   renderer: Any) -> None:
    """The legend below the panels, in as many columns (up to ``ncols``) as fit the width."""
    handles, labels = _entries(handles, labels, source or fig.axes[0])
    kwargs = dict(kwargs)
    most = kwargs.pop("ncols", 3)
    for ncols in range(max(1, min(most, len(handles))), 0, -1):
        leg = fig.legend(handles, labels, loc="outside lower center", ncols=ncols, **kwargs)
        if leg.get_window_extent(renderer).width <= fig.bbox.width - 4 or ncols == 1:
            return
        leg.remove()


def _check(fig: Figure, name: str, renderer: Any) -> list[str]:
    """What breaks the conventions in a drawn figure (empty: nothing)."""
    problems = []
    for leg in [*fig.legends, *(ax.get_legend() for ax in fig.axes)]:
        box = leg.get_window_extent(renderer) if leg is not None else None
        if box is not None and not (fig.bbox.contains(*box.min) and fig.bbox.contains(*box.max)):
            problems.append("a legend reaches beyond the figure")
    for text in fig.findobj(Text):
        if text.get_visible() and text.get_text().strip() and text.get_fontsize() < MIN_FONT_PT:
            problems.append(f"{text.get_text()[:30]!r} is {text.get_fontsize():g} pt")
    for ax in fig.axes:
        leg = ax.get_legend()
        if leg is not None and not getattr(leg, "_figstyle_outside", False) and _covers(
                ax, leg.get_window_extent(renderer), renderer):
            problems.append(f"the legend of {ax.get_title()!r} covers data")
        for which, axis in (("x", ax.xaxis), ("y", ax.yaxis)):
            lo, hi = sorted(axis.get_view_interval())
            locs = [x for x in (*axis.get_majorticklocs(), *axis.get_minorticklocs())
                    if lo <= x <= hi]
            texts = [t for t in axis.get_ticklabels(which="both")
                     if t.get_visible() and t.get_text()]
            if axis.get_visible() and len(texts) < min(2, len(locs)):
                problems.append(f"the {which} axis of {ax.get_title()!r} has "
                                f"{len(texts)} tick labels for {len(locs)} ticks")
    return [f"{name}: {p}" for p in problems]


def own_styles(fig: Figure) -> None:
    """Leave the line styles of ``fig`` alone in :func:`save` (a figure that keeps
    coinciding curves apart itself, e.g. with proxy legend entries for its styles)."""
    fig._figstyle_own_styles = True  # type: ignore[attr-defined]


def save(fig: Figure, path: Path, dpi: int = DPI) -> None:
    """Apply the conventions to ``fig``, check them, and write it to ``path`` atomically.

    Restyles coinciding lines, places the legends asked for, labels log axes
    plainly; then the figure must have no text under :data:`MIN_FONT_PT`, no
    legend over its data and no panel without tick labels.

    Raises
    ------
    ValueError
        The figure breaks a convention (nothing is written then); the message
        says which.
    """
    path = Path(path)
    try:
        with style():
            for ax in fig.axes:
                _plain_log(ax)
            fig.draw_without_rendering()
            if not getattr(fig, "_figstyle_own_styles", False):
                _restyle(fig)
            renderer = fig.canvas.get_renderer()
            request = getattr(fig, "_figstyle_legend", None)
            if request is not None:
                _figure_legend(fig, *request, renderer)
            asked = [ax for ax in fig.axes if hasattr(ax, "_figstyle_legend")]
            if request is not None and not asked:
                fig.draw_without_rendering()  # the layout with the figure legend in place
            for _ in range(3 if asked else 0):  # placing a legend outside moves the panels
                fig.draw_without_rendering()
                for ax in asked:
                    handles, labels, kwargs = ax._figstyle_legend
                    _place(ax, handles, labels, kwargs, renderer)
                fig.draw_without_rendering()
                if not any(_covers(ax, ax.get_legend().get_window_extent(renderer), renderer)
                           for ax in asked
                           if not getattr(ax.get_legend(), "_figstyle_outside", False)):
                    break
            problems = _check(fig, path.name, renderer)
            if problems:
                raise ValueError("; ".join(problems))
            tmp = path.with_name(f".{path.name}.tmp.png")
            fig.savefig(tmp, dpi=dpi)
            tmp.replace(path)
    finally:
        plt.close(fig)


def write_all(figdir: Path, figures: Iterable[tuple[str, Callable[[], Figure | None]]]
              ) -> list[str]:
    """Draw each ``(file name, draw)`` in turn and :func:`save` it into ``figdir``.

    ``figdir`` is made if missing. A ``draw`` that returns None (no data for
    its figure) writes nothing. Each figure is saved before the next is drawn,
    so at most one is in memory.

    Returns
    -------
    list of str
        The file names written, in the order given.
    """
    figdir = Path(figdir)
    figdir.mkdir(exist_ok=True)
    made = []
    for name, draw in figures:
        fig = draw()
        if fig is not None:
            save(fig, figdir / name)
            made.append(name)
    return made


def proxy(**kwargs: Any) -> Line2D:
    """A legend entry drawn nowhere else (one colour for a scenario, one dash for a variant)."""
    return Line2D([], [], **kwargs)


def swatch(color: Any, **kwargs: Any) -> Patch:
    """A filled legend entry of one colour (e.g. for bars)."""
    return Patch(facecolor=color, **kwargs)

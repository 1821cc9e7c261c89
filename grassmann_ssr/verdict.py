"""What a stream diagnostic says, for a person: the terminal verdict, the JSON record, the figure.

:func:`grassmann_ssr.theory.diagnose` (or :func:`grassmann_ssr.streams.diagnose_stream`)
returns a :class:`~grassmann_ssr.theory.Diagnosis`; this module turns it into
what the ``grassmann-ssr diagnose`` command shows.

Public API
----------
predictions, Prediction, PLACEMENT_WORDS, best_window
    The predicted best SSR window and MSD ratio per feed and placement
    (post hoc, the cascade; inside the model's loop, the feedback).
verdict_lines, advice
    The verdict as lines under 100 characters, and its one sentence of advice.
record
    Every number of a diagnosis as a JSON-ready dict.
figure
    The variogram with its fit, and the predicted MSD ratio against the window
    (matplotlib, optional; imported only here, when called).
"""

from __future__ import annotations

import math
import textwrap
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import theory
from ._validation import check_int, choice
from .selfexpr import FEEDS

__all__ = [
    "PLACEMENT_WORDS",
    "Prediction",
    "advice",
    "best_window",
    "figure",
    "predictions",
    "record",
    "verdict_lines",
]

#: Where SSR sits, with the words the verdict uses: (placement, words).
PLACEMENT_WORDS = (("cascade", "post hoc (cascade)"), ("feedback", "inside the loop (feedback)"))
#: Verdict lines are wrapped to this width (under 100 characters).
WIDTH = 98


@dataclass(frozen=True)
class Prediction:
    """SSR's predicted best window and MSD ratio for one feed and placement.

    Attributes
    ----------
    feed : str
        "raw" or "corrected".
    placement : str
        "cascade" (post hoc, on the recorded stream) or "feedback" (inside
        the model's loop, Algorithm 1 of the paper).
    best_window : int or float
        The best window (NaN where the stream does not determine it).
    ratio : float
        Predicted MSD with SSR at that window over the MSD without.
    interval_window, interval_ratio : (float, float)
        95 % bootstrap intervals (the cascade's, from the diagnosis; NaN for
        the feedback, whose replicates the diagnosis does not keep).
    """

    feed: str
    placement: str
    best_window: int | float
    ratio: float
    interval_window: tuple[float, float]
    interval_ratio: tuple[float, float]


def best_window(d: theory.Diagnosis, feed: str = "raw", placement: str = "feedback", *,
                max_window: int = 4096) -> tuple[int | float, float]:
    """The integer window minimising the predicted MSD for ``feed`` and ``placement``; its ratio.

    Windows are scanned from 1 until the lag term alone, the lag cost of the
    fitted truth variogram (:func:`grassmann_ssr.theory.lag_cost`; ``v^2
    L_g(k)^2`` for a geodesic), exceeds the best MSD found (the cost grows
    with k: no larger window can win), as
    :func:`grassmann_ssr.theory.optimal_window` scans; the MSD is that of
    :func:`grassmann_ssr.theory.total_filter` (docs/theory.md, T2 to T5,
    T15), the ratio :meth:`~grassmann_ssr.theory.Diagnosis.predicted_ratio`.

    Parameters
    ----------
    d : Diagnosis
    feed : {"raw", "corrected"}, optional
    placement : {"cascade", "feedback"}, optional
    max_window : int, optional
        The largest window scanned (``math.inf`` is returned beyond it).

    Returns
    -------
    (int or float, float)
        The window (1 when the stream has no noise) and its predicted MSD
        ratio; both NaN where the diagnosis is not identifiable (its reason
        says why) or the scan has not settled by ``max_window``.

    Examples
    --------
    >>> from grassmann_ssr import trajectories
    >>> tr = trajectories.make_trajectory("smooth", 16, 2, 600, rng=0, speed=0.002,
    ...                                   drift=[trajectories.IIDNoise(0.01)])
    >>> d = theory.diagnose(tr.observed, n_boot=0)
    >>> best_window(d, "raw", "cascade")[0] == d.best_window["raw"]
    True
    """
    feed = choice(feed, FEEDS, "feed")
    placement = choice(placement, theory.PLACEMENTS, "placement")
    max_window = check_int(max_window, "max_window", 1)
    if not d.identifiable:
        return math.nan, math.nan
    truth, noise, beta = d.truth, d.noise, d.memory
    base = theory.exponential_filter(beta).msd(truth, noise)
    if not base > 0:
        return 1, math.nan
    if noise <= 0:
        return 1, 1.0  # nothing to average: any window only adds lag
    best_k, best = 1, base
    for k in range(2, max_window + 1):
        g = theory.total_filter(k, feed=feed, memory=beta, placement=placement)
        lag_term = theory.lag_cost(g, truth)
        if lag_term > best:
            break
        value = lag_term + noise * g.noise_gain
        if value < best:
            best_k, best = k, value
    else:
        return math.nan, math.nan
    return best_k, best / base


def predictions(d: theory.Diagnosis, *, max_window: int = 4096) -> list[Prediction]:
    """The best window and ratio per feed (raw, corrected) and placement (cascade, feedback).

    Parameters
    ----------
    d : Diagnosis
    max_window : int, optional
        The largest window scanned for the feedback placement.

    Returns
    -------
    list of Prediction
        Feed-major: (raw, cascade), (raw, feedback), (corrected, cascade),
        (corrected, feedback). The cascade's are the diagnosis's own
        (``d.best_window``, ``d.ratio``, ``d.intervals``); the feedback's
        are scanned with :func:`grassmann_ssr.theory.total_filter`.

    Examples
    --------
    >>> from grassmann_ssr import trajectories
    >>> tr = trajectories.make_trajectory("smooth", 16, 2, 600, rng=0, speed=0.002,
    ...                                   drift=[trajectories.IIDNoise(0.01)])
    >>> d = theory.diagnose(tr.observed, n_boot=0)
    >>> [(p.feed, p.placement, p.best_window) for p in predictions(d)][:2]  # no memory: alike
    [('raw', 'cascade', 12), ('raw', 'feedback', 12)]
    """
    max_window = check_int(max_window, "max_window", 1)
    out = []
    nan2 = (math.nan, math.nan)
    for feed in sorted(FEEDS, key=lambda f: f != "raw"):  # raw first: the paper's default
        for placement, _ in PLACEMENT_WORDS:
            if placement == "cascade":
                out.append(Prediction(feed, placement, d.best_window[feed], d.ratio[feed],
                                      d.intervals.get(f"best_window/{feed}", nan2),
                                      d.intervals.get(f"ratio/{feed}", nan2)))
            else:
                k, ratio = best_window(d, feed, placement, max_window=max_window)
                out.append(Prediction(feed, placement, k, ratio, nan2, nan2))
    return out


def _num(x: float | None, digits: int = 3) -> str:
    if x is None:
        return "n/a"
    if not math.isfinite(x):
        return "inf" if x > 0 else ("nan" if math.isnan(x) else "-inf")
    return f"{x:.{digits}g}"


def _interval(iv: tuple[float, float]) -> str:
    lo, hi = iv
    if not (math.isfinite(lo) or math.isfinite(hi)):
        return ""
    return f"95 % {_num(lo)} to {_num(hi)}"


def _window(k: float) -> str:
    if math.isnan(k):
        return "no window (not determined)"
    return "any long window" if math.isinf(k) else f"k = {int(k)}"


def advice(d: theory.Diagnosis, preds: list[Prediction]) -> str:
    """The verdict's one plain sentence of advice.

    Examples
    --------
    >>> from grassmann_ssr import trajectories
    >>> tr = trajectories.make_trajectory("smooth", 16, 2, 600, rng=0, speed=0.002,
    ...                                   drift=[trajectories.IIDNoise(0.01)])
    >>> d = theory.diagnose(tr.observed, n_boot=0)
    >>> advice(d, predictions(d))[:81]
    'SSR should help: applied post hoc to the recorded states, a raw-feed window of 12'
    """
    if not d.identifiable:
        short = d.reason.split(";")[0]
        return (f"Do not decide from this stream: {short}; record a longer stream (or raise "
                f"--max-lag) and run this again.")
    finite = [p for p in preds if math.isfinite(p.ratio)]
    if any(math.isinf(p.best_window) for p in preds):
        return ("The state looks static at this precision: the longer the window the better, "
                "and the law gives no best window; check that the recorded state moves.")
    best = min(finite, key=lambda p: p.ratio) if finite else None
    if best is None or best.best_window == 1 or best.ratio >= 0.95:
        ratio = "" if best is None else f" (at best a ratio of {best.ratio:.2f})"
        return (f"SSR is not predicted to help{ratio}: the state moves too fast for its "
                f"noise to be averaged away; leave it off.")
    where = "applied post hoc to the recorded states" if best.placement == "cascade" else \
        "inside the model's loop"
    return (f"SSR should help: {where}, a {best.feed}-feed window of {int(best.best_window)} "
            f"is predicted to cut the mean squared error to {best.ratio:.0%} of the model's "
            f"own.")


def _wrap(label: str, text: str) -> list[str]:
    return textwrap.wrap(text, WIDTH, initial_indent=f"{label:<9}",
                         subsequent_indent=" " * 9, break_on_hyphens=False) or [label]


def verdict_lines(d: theory.Diagnosis, *, stream: str = "", preds: list[Prediction] | None
                  = None, coordinates: int | None = None) -> list[str]:
    """The terminal verdict: each line under 100 characters.

    Parameters
    ----------
    d : Diagnosis
    stream : str, optional
        One phrase describing the input (frames, shape, format).
    preds : list of Prediction, optional
        :func:`predictions` of ``d`` (computed when not given).
    coordinates : int, optional
        ``s = r (n - r)`` for a stream of bases (shown with ``sigma``).

    Returns
    -------
    list of str

    Examples
    --------
    >>> from grassmann_ssr import trajectories
    >>> tr = trajectories.make_trajectory("smooth", 16, 2, 600, rng=0, speed=0.002,
    ...                                   drift=[trajectories.IIDNoise(0.01)])
    >>> d = theory.diagnose(tr.observed, n_boot=0)
    >>> lines = verdict_lines(d, stream="600 bases (16, 2)")
    >>> max(len(line) for line in lines) < 100
    True
    >>> lines[1]
    'verdict  identifiable: the errors decorrelate within 64 frames'
    """
    preds = predictions(d) if preds is None else preds
    iv = d.intervals
    nan2 = (math.nan, math.nan)
    lags = len(d.lags)
    metric = "projection distance" if d.metric == "projection" else "Frobenius distance"
    lines = _wrap("stream", f"{stream}; {metric}; lags 1 to {lags}" if stream else
                  f"{metric}; lags 1 to {lags}")
    if d.identifiable:
        why = f"the errors decorrelate within {lags} frames"
        if all(math.isfinite(x) for x in iv.get("ratio/raw", nan2)):
            why += " and the predicted ratio is determined"
        lines += _wrap("verdict", f"identifiable: {why}")
    else:
        lines += _wrap("verdict", f"NOT identifiable: {d.reason}")
    lines += _wrap("speed", f"v = {_num(d.speed)} per frame (RMS step)   "
                            f"{_interval(iv.get('speed', nan2))}")
    lines += _wrap("truth", f"variogram a l^alpha, alpha = {_num(d.truth_exponent)} (2: constant "
                            f"speed, 1: a random walk)   "
                            f"{_interval(iv.get('truth_exponent', nan2))}")
    noise = f"sigma^2 s = {_num(d.noise)} per frame"
    if d.sigma is not None:
        noise += f" (sigma = {_num(d.sigma)}" + (f", s = {coordinates})" if coordinates else ")")
    lines += _wrap("noise", f"{noise}   {_interval(iv.get('noise', nan2))}")
    corr = "" if d.memory <= 0 else \
        f" (errors correlate as beta^l: 1/e after {-1 / math.log(d.memory):.3g} frames)"
    lines += _wrap("memory", f"beta = {_num(d.memory)}{corr}   "
                             f"{_interval(iv.get('memory', nan2))}")
    lines += _wrap("SSR", "best window k and predicted MSD ratio to no SSR (below 1: SSR helps)")
    for p in preds:
        where = dict(PLACEMENT_WORDS)[p.placement]
        text = f"{p.feed} feed, {where}: {_window(p.best_window)}, ratio {_num(p.ratio)}"
        extra = _interval(p.interval_ratio)
        if extra:
            text += f" ({extra})"
        elif p.placement == "feedback":
            text += " (no interval)"
        lines += textwrap.wrap(text, WIDTH, initial_indent="  - ", subsequent_indent=" " * 6)
    lines += _wrap("advice", advice(d, preds))
    return lines


def _json_number(x: Any) -> Any:
    """A number for JSON: finite floats as they are, infinities as "inf"/"-inf", NaN as null."""
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        if math.isnan(x):
            return None
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return x
    if x is None or isinstance(x, str):
        return x
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_json_number(v) for v in x]
    if isinstance(x, dict):
        return {str(k): _json_number(v) for k, v in x.items()}
    raise TypeError(f"not a JSON number: {type(x).__name__}")


def record(d: theory.Diagnosis, preds: list[Prediction] | None = None, **extra: Any) -> dict:
    """Every number of the diagnosis, its predictions and ``extra`` (input, options), for JSON.

    Non-finite numbers are written as ``"inf"``/``"-inf"`` (strings) and NaN
    as ``null``, so the file is strict JSON.

    Examples
    --------
    >>> from grassmann_ssr import trajectories
    >>> tr = trajectories.make_trajectory("smooth", 16, 2, 600, rng=0, speed=0.002,
    ...                                   drift=[trajectories.IIDNoise(0.01)])
    >>> rec = record(theory.diagnose(tr.observed, n_boot=0))
    >>> rec["predictions"][0]["best_window"], rec["intervals"]["speed"]
    (12, [None, None])
    """
    preds = predictions(d) if preds is None else preds
    out = {
        "identifiable": d.identifiable,
        "reason": d.reason,
        "metric": d.metric,
        "speed": d.speed,
        "noise": d.noise,
        "sigma": d.sigma,
        "memory": d.memory,
        "error_variance": d.error_variance,
        "truth_scale": d.truth_scale,
        "truth_exponent": d.truth_exponent,
        "intervals": {k: list(v) for k, v in d.intervals.items()},
        "predictions": [
            {"feed": p.feed, "placement": p.placement, "best_window": p.best_window,
             "ratio": p.ratio,
             "interval_best_window": list(p.interval_window),
             "interval_ratio": list(p.interval_ratio)} for p in preds],
        "advice": advice(d, preds),
        "variogram": {"lags": d.lags, "measured": d.variogram, "fitted": d.fitted},
    }
    out.update(extra)
    return _json_number(out)


def figure(d: theory.Diagnosis, preds: list[Prediction] | None = None, *, title: str = "",
           max_window: int | None = None) -> Any:
    """The variogram with its fit, and the predicted MSD ratio against the window k.

    Follows the figure conventions of the project's studies: no text under
    9 pt at the saved size (110 dpi), the legend below the panels (off the
    data), every panel with its own tick labels.

    Parameters
    ----------
    d : Diagnosis
    preds : list of Prediction, optional
    title : str, optional
        The figure's title (the input's name).
    max_window : int, optional
        The largest k drawn; default ``max(16, 3 * the largest finite best window)``
        (at most 256).

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    ImportError
        matplotlib is not installed.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    preds = predictions(d) if preds is None else preds
    finite = [int(p.best_window) for p in preds if math.isfinite(p.best_window)]
    kmax = max_window or min(256, max(16, 3 * max(finite, default=1)))
    kmax = check_int(kmax, "max_window", 2)
    rc = {"font.size": 10, "axes.titlesize": 10.5, "axes.labelsize": 10,
          "xtick.labelsize": 9, "ytick.labelsize": 9, "legend.fontsize": 9,
          "figure.titlesize": 11, "legend.framealpha": 0.9}
    with plt.rc_context(rc):
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4.4), layout="constrained")
        lags = d.lags
        ax1.plot(lags, d.variogram, "o", ms=3.5, color="0.15", label="measured variogram")
        ax1.plot(lags, d.fitted, "-", color="C0", lw=1.8, label="fit: truth part + error part")
        lag_term = d.truth_part
        err_term = d.error_part
        if np.any(lag_term > 0):
            ax1.plot(lags, lag_term, "--", color="C1", lw=1.2,
                     label=f"truth a l^\u03b1 seen through the memory "
                           f"(\u03b1 = {d.truth_exponent:.2f})")
        if np.any(err_term > 0):
            ax1.plot(lags, err_term, ":", color="C2", lw=1.5,
                     label="error term 2c(1 - β^l)")
        ax1.set_xscale("log")
        if np.all(d.variogram > 0):
            ax1.set_yscale("log")
            # The components may fall far below the data at small lags: show the data's range.
            top = max(float(d.variogram.max()), float(d.fitted.max()))
            ax1.set_ylim(0.3 * float(d.variogram.min()), 2.0 * top)
        ax1.set_xlabel("lag l (frames)")
        ax1.set_ylabel("E d(S_t, S_t+l)²")
        ax1.set_title("variogram of the stream and its fit")
        ks = np.arange(1, kmax + 1)
        styles = {("raw", "cascade"): ("C0", "-"), ("raw", "feedback"): ("C0", "--"),
                  ("corrected", "cascade"): ("C3", "-"), ("corrected", "feedback"): ("C3", "--")}
        for p in preds:
            color, ls = styles[(p.feed, p.placement)]
            ratio = [d.predicted_ratio(int(k), p.feed, p.placement) for k in ks]
            words = dict(PLACEMENT_WORDS)[p.placement].split(" (")[0]
            ax2.plot(ks, ratio, ls, color=color, lw=1.6, label=f"{p.feed} feed, {words}")
            if math.isfinite(p.best_window) and p.best_window <= kmax:
                ax2.plot([p.best_window], [p.ratio], "o", color=color, ms=6, mfc="white")
        ax2.axhline(1.0, color="0.5", lw=1.0, ls=":", label="no SSR (ratio 1)")
        ax2.plot([], [], "o", color="0.3", mfc="white", label="best window")
        ax2.set_xscale("log")
        ax2.set_yscale("log")
        # Ratios far above 1 (long windows that only lag) would flatten the useful part.
        low = min([p.ratio for p in preds if math.isfinite(p.ratio) and p.ratio > 0],
                  default=0.5)
        ax2.set_ylim(0.7 * min(low, 1.0), 3.0)
        ax2.set_xlabel("window k")
        ax2.set_ylabel("predicted MSD / MSD without SSR")
        ax2.set_title("predicted effect of SSR")
        for ax in (ax1, ax2):
            ax.grid(True, which="major", alpha=0.3)
            for axis in (ax.xaxis, ax.yaxis):
                if axis.get_scale() == "log":  # read 0.5, 1, 2 rather than 5x10^-1
                    axis.set_major_locator(LogLocator(10, subs=(1.0, 2.0, 5.0)))
                    axis.set_major_formatter(FuncFormatter(lambda x, _: f"{x:g}"))
                    axis.set_minor_formatter(NullFormatter())
        handles = [h for ax in (ax1, ax2) for h in ax.get_legend_handles_labels()[0]]
        labels = [lb for ax in (ax1, ax2) for lb in ax.get_legend_handles_labels()[1]]
        fig.legend(handles, labels, loc="outside lower center", ncols=3, frameon=False)
        if title:
            fig.suptitle(title)
    return fig


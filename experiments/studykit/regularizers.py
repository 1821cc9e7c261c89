"""One way to name a streaming regularizer in a study: :class:`RegularizerSpec`.

A specification, not the regularizer: its fields are what a study's rows
record, :attr:`RegularizerSpec.label` is how a cell id names it, and
:meth:`RegularizerSpec.build` makes the
:class:`grassmann_ssr.selfexpr.StreamingRegularizer` it names. The drift
sweep and the real-motion study both specify their regularizers this way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from grassmann_ssr import selfexpr
from grassmann_ssr.alphabeta import GeodesicAlphaBeta
from grassmann_ssr.frontier import ramp_filter

__all__ = ["FAMILIES", "NONE", "RegularizerSpec"]

#: The regularizer families: none, FuseAlpha, SSR, the convex-frontier ramp (a fixed window,
#: docs/theory.md T11) and the geodesic alpha-beta filter (docs/alphabeta.md).
FAMILIES = ("none", "fuse", "ssr", "ramp", "alphabeta")


@dataclass(frozen=True)
class RegularizerSpec:
    """What regularizer a run uses: ``none``, ``fuse`` (FuseAlpha) or ``ssr``.

    ``alpha`` is FuseAlpha's (NaN for the other families); ``affinity``,
    ``combine`` and ``feed`` are SSR's (empty for the others; ``feed`` is
    ``"raw"`` for the ramp, whose window keeps raw states). ``lag`` is the
    ramp's lag in frames (:func:`grassmann_ssr.frontier.ramp_filter`), and
    ``index`` the alpha-beta filter's tracking index, which sets its gains
    (:meth:`grassmann_ssr.alphabeta.GeodesicAlphaBeta.from_tracking_index`);
    NaN for the other families. The window is not part of the
    specification: a study sets it per run (the ramp's and the alpha-beta
    filter's ignore it).

    Examples
    --------
    >>> RegularizerSpec("ssr", affinity="dot", combine="linear", feed="raw").label
    'ssr(dot,linear,raw)'
    >>> RegularizerSpec("fuse", alpha=0.5).build(8)
    FuseAlpha(alpha=0.5, feed='corrected', retraction=None)
    >>> RegularizerSpec("ramp", lag=1.0, feed="raw").build(1)
    FixedWindow(taps=[0.4, 0.30000000000000004, 0.2, 0.1], combine='linear')
    >>> RegularizerSpec("alphabeta", index=1.0).label
    'alphabeta(index=1.0)'
    """

    name: str
    alpha: float = math.nan
    affinity: str = ""
    combine: str = ""
    feed: str = ""
    lag: float = math.nan
    index: float = math.nan

    def __post_init__(self) -> None:
        if self.name not in FAMILIES:
            raise ValueError(f"name: expected one of {', '.join(map(repr, FAMILIES))}, "
                             f"got {self.name!r}")
        for family, value, what in (("ramp", self.lag, "lag"),
                                    ("alphabeta", self.index, "index")):
            if (self.name == family) != math.isfinite(value):
                raise ValueError(f"{what}: expected a finite number for {family!r} and NaN "
                                 f"otherwise, got {value!r} for {self.name!r}")

    @property
    def label(self) -> str:
        """The name of the regularizer in a cell id and in a row's ``regularizer`` column."""
        if self.name == "none":
            return "none"
        if self.name == "fuse":
            return f"fuse(a={self.alpha!r})"
        if self.name == "ramp":
            return f"ramp(L={self.lag!r})"
        if self.name == "alphabeta":
            return f"alphabeta(index={self.index!r})"
        return f"ssr({self.affinity},{self.combine},{self.feed})"

    def build(self, window: int) -> selfexpr.StreamingRegularizer:
        """The regularizer: :class:`~grassmann_ssr.selfexpr.Identity` for ``none``."""
        if self.name == "none":
            return selfexpr.Identity()
        if self.name == "fuse":
            return selfexpr.FuseAlpha(self.alpha)
        if self.name == "ramp":
            return selfexpr.FixedWindow(ramp_filter(self.lag).b)
        if self.name == "alphabeta":
            return GeodesicAlphaBeta.from_tracking_index(self.index)
        return selfexpr.SSR(window=window, affinity=self.affinity, combine=self.combine,
                            feed=self.feed)


#: No regularizer.
NONE = RegularizerSpec("none")

"""Cells of the drift sweep: what one run is, how it is built, and how it is measured.

A *cell* is one (study, loop, scenario, drift, level, regularizer, window,
seed) combination. :func:`run_cell` runs it and returns one row of
``results.csv`` and the arrays its study asks it to keep (:attr:`Cell.keep`,
from :data:`ARRAYS`); it is a pure function of the cell (same cell, same
bytes), so cells can run in any process and in any order.

The loops:

``open``
    The observed states of :func:`grassmann_ssr.trajectories.make_trajectory`
    go straight into the regularizer (drift injected after the fact).
``tracker``, ``attention-overwrite``, ``attention-gated``
    Closed loop: token frames made from the *observed* (drifted) subspaces
    feed a toy recurrent model of :mod:`grassmann_ssr.toy_recurrent`; the
    regularizer corrects its state after every update and the corrected state
    is what the next update receives (the paper's Algorithm 1).

The deviation is ``dist_proj`` between the span of the (corrected) state's
Grassmann read-out and the ground truth ``U*(t)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

import sweep.law_cells
from grassmann_ssr import manifold, toy_recurrent, trajectories
from studykit import store
from studykit.choices import bad_choice
from studykit.regularizers import RegularizerSpec
from sweep.cell_id import ID_HEAD, ID_TAGS, join_cell_id
from sweep.vocab import POSTHOC_WINDOWS, TOKEN_NOISE, TOKENS_PER_FRAME, drift_kinds


@dataclass(frozen=True)
class Cell:
    """One run of the sweep. Every field but ``keep`` is part of the cell's identity.

    ``keep`` names the arrays of :data:`ARRAYS` the run stores beside its row
    (the plan's choice: what the report will need); it changes what is
    written, not what is computed.
    """

    study: str
    loop: str
    scenario: str
    drift: str
    level: float
    reg: RegularizerSpec
    window: int
    seed: int
    T: int
    n: int
    r: int
    speed: float
    stride: int = 1
    extras: tuple[tuple[str, float], ...] = field(default=())
    keep: tuple[str, ...] = field(default=(), compare=False)

    def __post_init__(self) -> None:
        unknown = [name for name in self.keep if name not in ARRAYS]
        if unknown:
            raise ValueError(bad_choice("keep", tuple(ARRAYS), unknown[0]))

    @property
    def cell_id(self) -> str:
        """A unique, readable id: every field, floats in round-trip ``repr`` form.

        Its grammar: :data:`ID_HEAD`, then the parts tagged by :data:`ID_TAGS`, then
        the extras; :func:`split_cell_id` reads it back.
        """
        head = dict(zip(ID_HEAD, (self.study, self.loop, self.scenario,
                                  f"{self.drift}={self.level!r}", self.reg.label), strict=True))
        fields = {"window": self.window, "speed": repr(self.speed), "T": self.T,
                  "stride": self.stride, "n": self.n, "r": self.r, "seed": self.seed}
        tagged = {ID_TAGS[f]: str(v) for f, v in fields.items()}
        tagged.update((k, repr(v)) for k, v in self.extras)
        return join_cell_id(head, tagged)


#: Level of each injector relative to the sweep's ``--level`` (the i.i.d. sigma), chosen so
#: that every injector gives a deviation of the same order over T = 200 frames: a random
#: walk grows like sigma sqrt(t), a bias like rate t; a burst and outliers are rare, so large.
LEVEL_SCALE = {"iid": 1.0, "random_walk": 0.1, "bias": 0.05, "burst": 5.0, "outlier": 5.0}
#: The drift kinds of the sweep: the injectors of the package that have a level scale.
DRIFTS = drift_kinds(LEVEL_SCALE)


def injector(drift: str, level: float, T: int) -> dict:
    """The drift injector of a cell, as a ``trajectories`` spec dict.

    ``level`` is the sweep's level; the injector's own parameter is
    ``LEVEL_SCALE[drift] * level`` (sigma per tangent coordinate for "iid",
    "random_walk", "burst" and "outlier"; radians per frame for "bias").
    """
    if drift not in LEVEL_SCALE:
        raise ValueError(bad_choice("drift", DRIFTS, drift))
    x = LEVEL_SCALE[drift] * level
    if drift == "iid":
        return {"kind": "iid", "sigma": x}
    if drift == "random_walk":
        return {"kind": "random_walk", "sigma": x}
    if drift == "bias":
        return {"kind": "bias", "rate": x}
    if drift == "burst":
        # An occlusion-like run of large errors over the middle fifth of the sequence.
        length = max(1, T // 5)
        return {"kind": "burst", "start": (T - length) // 2, "length": length, "sigma": x}
    # Outliers: 5% of the frames replaced by a large error around the truth.
    return {"kind": "outlier", "rate": 0.05, "sigma": x}


def weight_stats(weights: list, feed: str) -> dict[str, float]:
    """Effective window, distance from uniform and from identity, and lag of the weights.

    For the current row ``c`` over the ``w`` states of the window (oldest first):
    effective window ``1 / sum c_j^2``; ``||c - 1/w||_2``; ``||c - e_w||_2``; and
    the lag in frames, ``L_t = sum_j c_j (age_j + L_j)``, where ``L_j`` is the
    lag the state in slot ``j`` already carries: 0 for a raw state, and for the
    corrected feed the lag of the correction stored there (so the lag of a
    recursive filter is counted through its recursion; FuseAlpha(alpha) with the
    corrected feed settles at ``(1 - alpha) / alpha``). Averaged over the steps
    at which the regularizer ran.
    """
    eff, unif, ident, lag = [], [], [], []
    slot_lags: list[float] = []  # lag carried by each state pushed so far
    ages: dict[int, np.ndarray] = {}  # w - 1, ..., 0 per window size
    for c in weights:
        if c is None:
            continue
        c = np.asarray(c, dtype=np.float64)
        w = c.size
        # The Euclidean norms as numpy.linalg.norm computes them, sqrt(x . x), and
        # c - e_w as c with 1 taken from its last entry (x - 0.0 is x): the same bits
        # at a fraction of the calls, for each of the T rows of every cell.
        eff.append(1.0 / float((c * c).sum()))
        d = c - 1.0 / w
        unif.append(math.sqrt(d.dot(d)))
        d = c.copy()
        d[-1] -= 1.0
        ident.append(math.sqrt(d.dot(d)))
        if w not in ages:
            ages[w] = np.arange(w - 1, -1, -1)
        carried = np.array([*slot_lags[len(slot_lags) - (w - 1) :][: w - 1], 0.0])
        L = float((c * (ages[w] + carried)).sum())
        lag.append(L)
        slot_lags.append(L if feed == "corrected" else 0.0)
    if not eff:
        return dict.fromkeys(("eff_window", "dist_uniform", "dist_identity", "lag"), math.nan)
    return {
        "eff_window": float(np.mean(eff)),
        "dist_uniform": float(np.mean(unif)),
        "dist_identity": float(np.mean(ident)),
        "lag": float(np.mean(lag)),
    }


def make_cell_trajectory(cell: Cell) -> trajectories.Trajectory:
    """The trajectory of a cell (a sparse cell subsamples a dense one with its stride)."""
    kwargs: dict = {"speed": cell.speed}
    extras = dict(cell.extras)
    if cell.scenario == "sparse":
        kwargs.update(base="smooth", stride=cell.stride)
    if cell.scenario == "loop" and "period" in extras:
        kwargs["period"] = int(extras["period"])
    drift = [injector(cell.drift, cell.level, cell.T)] if cell.level > 0 else []
    return trajectories.make_trajectory(
        cell.scenario, cell.n, cell.r, cell.T, rng=cell.seed, drift=drift, **kwargs
    )


def along_track_lag(estimates: np.ndarray, truth: np.ndarray) -> float:
    """The lag of the estimates behind the truth, in frames, over the second half.

    At each frame ``t`` of the second half (``t >= T // 2``, the frames of
    ``msd_tail``): the error ``E_t = log_(U*(t))(span of estimate t)`` projected on
    the truth's last step, ``D_t = log_(U*(t))(U*(t - 1))``, as
    ``<E_t, D_t> / ||D_t||^2``; the mean over those frames. On a truth at constant
    speed the linearised estimate is ``U*(t - L)`` plus noise (docs/theory.md, T1),
    so this measures ``L`` directly; the noise averages out. NaN for a truth that
    does not move.
    """
    h = truth.shape[0] // 2
    if h < 1:
        return math.nan
    E = manifold.log(truth[h:], manifold.orthonormalize(estimates[h:]))
    D = manifold.log(truth[h:], truth[h - 1 : -1])
    step2 = np.einsum("tij,tij->t", D, D)
    if not np.all(step2 > 0):
        return math.nan
    return float(np.mean(np.einsum("tij,tij->t", E, D) / step2))


def _open_loop(traj: trajectories.Trajectory, reg) -> tuple[np.ndarray, list, np.ndarray]:
    """Regularize the observed states directly; deviations, weights and the outputs."""
    reg.reset()
    outs = np.empty_like(traj.truth)
    weights: list = []
    for t in range(traj.T):
        if traj.dropped[t] and t > 0:
            # CUT3R's update mask: an invalid frame leaves the state as it was.
            outs[t] = outs[t - 1]
            weights.append(None)
            continue
        outs[t] = reg.step(traj.observed[t])
        weights.append(None if reg.last_weights is None else np.array(reg.last_weights))
    # A linear combination of bases is not orthonormal: measure its span (one
    # batched QR after the loop; the regularizer itself saw the raw combination).
    return manifold.dist_proj(manifold.orthonormalize(outs), traj.truth), weights, outs


def _closed_loop(cell: Cell, traj: trajectories.Trajectory, reg,
                 keep_readouts: bool = False) -> toy_recurrent.RunResult:
    fr = trajectories.frames(
        traj, TOKENS_PER_FRAME, TOKEN_NOISE, rng=cell.seed + 1_000_003, source="observed"
    )
    # Both models start in the truth U*(0): the sweep measures drift away from a
    # correct state, not the convergence transient from a random one (which a
    # long-memory regularizer slows down; docs/testbed.md measures it separately).
    extras = dict(cell.extras)
    model = sweep.law_cells.make_model(cell.loop, cell.n, cell.r, traj.truth[0], cell.seed,
                                       extras.get("gamma"), extras.get("temperature"))
    return toy_recurrent.run(model, fr, regularizer=reg, truth=traj.truth,
                             keep_readouts=keep_readouts, keep_raw_deviations=False)


@dataclass(frozen=True)
class Simulation:
    """What one run of a cell produces, before any aggregation."""

    deviations: np.ndarray  # (T,)
    input_dev_mean: float  # the mean deviation of what the loop observed (NaN: none)
    weights: list  # per frame: the regularizer's current row, or None where it did not run
    recon_mean: float  # NaN in the open loop (no head)
    n_degenerate: int
    measured: dict = field(default_factory=dict)  # a study's own arrays (sweep.law_cells)


def simulate(cell: Cell) -> Simulation:
    """Run a cell: the one computation behind its row and the arrays it keeps."""
    if cell.study == "memory":
        dev, resp = sweep.law_cells.step_response(
            cell.loop, cell.n, cell.r, cell.T, cell.speed, cell.seed,
            dict(cell.extras).get("gamma"))
        return Simulation(dev, math.nan, [], math.nan, 0, {"step_response": resp})
    traj = make_cell_trajectory(cell)
    input_dev = float(np.mean(traj.deviation()))
    if cell.study == "diagnostic":
        dev, arrays = sweep.law_cells.diagnostic_run(traj, cell.loop, cell.seed,
                                                     POSTHOC_WINDOWS)
        return Simulation(dev, input_dev, [], math.nan, 0, arrays)
    reg = cell.reg.build(cell.window)
    # The lag is measured only for the cells that keep it (it needs the estimates).
    lag = "lag" in cell.keep
    if cell.loop == "open":
        dev, weights, outs = _open_loop(traj, reg)
        measured = {"lag": np.array([along_track_lag(outs, traj.truth)])} if lag else {}
        return Simulation(dev, input_dev, weights, math.nan, int(getattr(reg, "n_degenerate", 0)),
                          measured)
    res = _closed_loop(cell, traj, reg, keep_readouts=lag)
    finite = res.recon_errors[np.isfinite(res.recon_errors)]
    recon = float(np.mean(finite)) if finite.size else math.nan
    measured = {"lag": np.array([along_track_lag(res.readouts, traj.truth)])} if lag else {}
    return Simulation(np.asarray(res.deviations), input_dev, res.weights, recon,
                      int(res.n_degenerate), measured)


#: The arrays a cell can keep beside its row, by name (a study lists them in Cell.keep).
#: ``deviations``: the per-frame deviation curve, ``(T,)``. ``weights``: the regularizer's
#: current weight row of every step, ``(T, k)`` in the layout of
#: :func:`store.weight_rows`.
ARRAYS: dict[str, Callable[[Simulation], np.ndarray]] = {
    "deviations": lambda sim: np.asarray(sim.deviations),
    "weights": lambda sim: store.weight_rows(sim.weights),
    # The theory studies' own measurements (sweep.law_cells documents each; ``lag``, the
    # frontier study's: along_track_lag, shape (1,)).
    **{name: (lambda sim, name=name: sim.measured[name])
       for name in ("step_response", "diagnosis", "posthoc", "posthoc_windows",
                    "posthoc_at_prediction", "lag")},
}


def run_cell(cell: Cell) -> tuple[dict, dict[str, np.ndarray]]:
    """Run one cell: its row (a dict of plain Python values) and the arrays it keeps."""
    sim = simulate(cell)
    dev = sim.deviations
    row = {
        "cell_id": cell.cell_id,
        "study": cell.study,
        "loop": cell.loop,
        "scenario": cell.scenario,
        "drift": cell.drift,
        "level": cell.level,
        "regularizer": cell.reg.label,
        "reg_name": cell.reg.name,
        "alpha": cell.reg.alpha,
        "affinity": cell.reg.affinity,
        "combine": cell.reg.combine,
        "feed": cell.reg.feed,
        "window": cell.window,
        "speed": cell.speed,
        "stride": cell.stride,
        "T": cell.T,
        "n": cell.n,
        "r": cell.r,
        "seed": cell.seed,
        "dev_mean": float(np.mean(dev)),
        "dev_median": float(np.median(dev)),
        "dev_final": float(dev[-1]),
        # Mean squared deviation over the second half (past any warm-up of k <= T/2):
        # the quantity whose minimiser docs/ssr.md derives (claim 6).
        "msd_tail": float(np.mean(np.square(dev[len(dev) // 2 :]))),
        "input_dev_mean": sim.input_dev_mean,
        "recon_mean": sim.recon_mean,
        "n_degenerate": sim.n_degenerate,
    }
    if cell.reg.name == "alphabeta":
        # Its weights are those of the prediction and the observation on one geodesic,
        # not of a window of states: the window statistics do not apply to it.
        row.update(weight_stats([], "raw"))
    else:
        # FuseAlpha keeps its corrected output as the previous state (its default feed);
        # the ramp's window keeps raw states (its spec says so).
        feed = cell.reg.feed if cell.reg.name in ("ssr", "ramp") else "corrected"
        row.update(weight_stats(sim.weights, feed))
    return row, {name: ARRAYS[name](sim) for name in cell.keep}

"""Tests of grassmann_ssr.trajectories: scenarios, drift injectors, token frames.

Distances are measured with grassmann_ssr.manifold (tested on its own in
tests/test_manifold.py); everything asserted here follows from the definitions
in docs/testbed.md, never from a value the code under test printed.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grassmann_ssr import manifold as M
from grassmann_ssr.trajectories import (
    INJECTORS,
    SCENARIOS,
    BiasDrift,
    Burst,
    DroppedFrames,
    IIDNoise,
    LowTexture,
    Occlusion,
    Outliers,
    RandomWalk,
    Trajectory,
    frames,
    make_trajectory,
)

ORTHO_TOL = 1e-12
DIST_TOL = 1e-11  # geodesic distances from paired sine/cosine angles: a few ulps of pi/2 at most


def _orth_err(U: np.ndarray) -> float:
    r = U.shape[-1]
    return float(np.abs(np.swapaxes(U, -1, -2) @ U - np.eye(r)).max())


def _all_drift(T: int = 40) -> list:
    """One injector of each kind, on frames that exist for a trajectory of T frames."""
    return [
        IIDNoise(0.01, frames=slice(2, 6)),
        RandomWalk(0.005, frames=slice(8, 12)),
        BiasDrift(0.01, frames=slice(14, 18)),
        Burst(start=20, length=3, sigma=0.3),
        Outliers(frames=[t for t in (24,) if t < T]),
        DroppedFrames(frames=[t for t in (26, 27) if t < T]),
    ]


dims = st.tuples(st.integers(2, 9), st.integers(1, 8)).filter(lambda nr: nr[1] < nr[0])


# --------------------------------------------------------------------------- scenarios
def test_unknown_scenario_lists_the_valid_ones() -> None:
    with pytest.raises(ValueError, match=r"scenario: expected one of 'static', 'smooth', "
                       r"'segments', 'loop', 'sparse', got 'spiral'"):
        make_trajectory("spiral", 5, 2, 10, rng=0)


@settings(max_examples=40)
@given(scenario=st.sampled_from(SCENARIOS), nr=dims, T=st.integers(1, 30),
       seed=st.integers(0, 2**32 - 1), drift=st.booleans())
def test_truth_and_observed_are_orthonormal_stacks(scenario, nr, T, seed, drift) -> None:
    n, r = nr
    tr = make_trajectory(scenario, n, r, T, rng=seed, stride=3, period=7,
                         drift=_all_drift(T) if drift else ())
    assert isinstance(tr, Trajectory)
    assert tr.truth.shape == tr.observed.shape == (T, n, r)
    assert tr.truth.dtype == tr.observed.dtype == np.float64
    assert (tr.T, tr.n, tr.r) == (T, n, r)
    assert _orth_err(tr.truth) < ORTHO_TOL
    assert _orth_err(tr.observed) < ORTHO_TOL
    for a in (tr.segments, tr.corrupted, tr.dropped):
        assert a.shape == (T,)


@settings(max_examples=40)
@given(scenario=st.sampled_from(SCENARIOS), seed=st.integers(0, 2**32 - 1))
def test_same_seed_same_bytes(scenario, seed) -> None:
    a = make_trajectory(scenario, 6, 2, 30, rng=seed, stride=2, drift=_all_drift())
    b = make_trajectory(scenario, 6, 2, 30, rng=np.random.default_rng(seed), stride=2,
                        drift=_all_drift())
    assert a.truth.tobytes() == b.truth.tobytes()
    assert a.observed.tobytes() == b.observed.tobytes()
    assert [e.frames.tolist() for e in a.events] == [e.frames.tolist() for e in b.events]
    c = make_trajectory(scenario, 6, 2, 30, rng=seed + 1, stride=2, drift=_all_drift())
    assert c.truth.tobytes() != a.truth.tobytes()


@settings(max_examples=25)
@given(scenario=st.sampled_from(SCENARIOS), seed=st.integers(0, 2**32 - 1))
def test_truth_does_not_depend_on_the_drift(scenario, seed) -> None:
    clean = make_trajectory(scenario, 6, 2, 30, rng=seed, stride=2)
    dirty = make_trajectory(scenario, 6, 2, 30, rng=seed, stride=2, drift=_all_drift())
    assert clean.truth.tobytes() == dirty.truth.tobytes()
    # Without drift nothing is corrupted and the observed states are the truth, byte for byte.
    assert not clean.corrupted.any() and not clean.dropped.any()
    assert clean.observed.tobytes() == clean.truth.tobytes()
    # With drift, untouched frames are still the truth exactly.
    keep = ~dirty.corrupted
    assert keep.any()
    assert dirty.observed[keep].tobytes() == dirty.truth[keep].tobytes()


def test_static_is_one_subspace() -> None:
    tr = make_trajectory("static", 7, 3, 12, rng=3)
    for t in range(12):
        assert tr.truth[t].tobytes() == tr.truth[0].tobytes()
    assert (tr.segments == 0).all()


@settings(max_examples=60)
@given(nr=dims, speed=st.floats(0.0, 1.5), curvature=st.sampled_from([0.0, 0.05, 0.5]),
       seed=st.integers(0, 2**32 - 1))
def test_smooth_speed_is_exact(nr, speed, curvature, seed) -> None:
    # Proposition TB1: consecutive truth frames are exactly `speed` apart (geodesic distance).
    n, r = nr
    tr = make_trajectory("smooth", n, r, 25, rng=seed, speed=speed, curvature=curvature)
    d = M.dist_geodesic(tr.truth[:-1], tr.truth[1:])
    np.testing.assert_allclose(d, speed, rtol=0, atol=DIST_TOL)


def test_smooth_geodesic_is_a_geodesic_and_curvature_turns_it() -> None:
    # A geodesic: frames 0, t and 2t are collinear, d(0, 2t) = 2 d(0, t) (while minimising).
    g = make_trajectory("smooth", 8, 2, 21, rng=5, speed=0.05)
    d1 = float(M.dist_geodesic(g.truth[0], g.truth[10]))
    d2 = float(M.dist_geodesic(g.truth[0], g.truth[20]))
    assert abs(d1 - 0.5) < DIST_TOL and abs(d2 - 1.0) < DIST_TOL
    # A curving path covers less distance than its length.
    c = make_trajectory("smooth", 8, 2, 21, rng=5, speed=0.05, curvature=0.2)
    assert float(M.dist_geodesic(c.truth[0], c.truth[20])) < 0.9


@settings(max_examples=30)
@given(seg=st.integers(1, 9), speed=st.floats(0.0, 0.3), seed=st.integers(0, 2**32 - 1),
       switch=st.one_of(st.none(), st.floats(0.1, 1.5)))
def test_segments_are_piecewise_geodesics_with_switches(seg, speed, seed, switch) -> None:
    # Proposition TB1 (segments).
    T = 30
    tr = make_trajectory("segments", 7, 2, T, rng=seed, speed=speed, segment_length=seg,
                         switch_angle=switch)
    np.testing.assert_array_equal(tr.segments, np.arange(T) // seg)
    d = M.dist_geodesic(tr.truth[:-1], tr.truth[1:])
    within = tr.segments[1:] == tr.segments[:-1]
    np.testing.assert_allclose(d[within], speed, atol=DIST_TOL, rtol=0)
    if switch is not None and (~within).any():
        np.testing.assert_allclose(d[~within], switch, atol=DIST_TOL, rtol=0)


def test_segments_with_haar_switches_jump_far() -> None:
    tr = make_trajectory("segments", 10, 3, 100, rng=0, speed=0.01, segment_length=10)
    d = M.dist_geodesic(tr.truth[:-1], tr.truth[1:])
    switches = np.flatnonzero(np.diff(tr.segments))
    assert switches.size == 9
    # Independent Haar points in G(10, 3) are about 2 radians apart; steps inside are 0.01.
    assert d[switches].min() > 0.5


@settings(max_examples=30)
@given(period=st.integers(2, 20), radius=st.floats(0.01, 0.5), seed=st.integers(0, 2**32 - 1))
def test_loop_revisits_exactly(period, radius, seed) -> None:
    # Proposition TB2: truth[t + period] == truth[t] byte for byte; labels are laps.
    T = 3 * period + 1
    tr = make_trajectory("loop", 6, 2, T, rng=seed, period=period, radius=radius)
    assert tr.truth[period:].tobytes() == tr.truth[:-period].tobytes()
    np.testing.assert_array_equal(tr.segments, np.arange(T) // period)
    # Every frame lies on a circle of tangent radius `radius` around one centre: two frames are
    # at most 2 radius apart, and the frame half a lap away is the farthest (exactly 2 radius
    # for even periods, both points being exp(U0, +-radius H1)).
    d = M.dist_geodesic(tr.truth[0], tr.truth[:period])
    assert d.max() <= 2 * radius + DIST_TOL
    if period % 2 == 0:
        assert abs(d[period // 2] - 2 * radius) < 1e-9


def test_loop_speed_is_about_circumference_over_period() -> None:
    for radius in (0.05, 0.3, 0.5):
        tr = make_trajectory("loop", 10, 3, 100, rng=1, period=50, radius=radius)
        d = M.dist_geodesic(tr.truth[:-1], tr.truth[1:])
        nominal = 2 * np.pi * radius / 50
        # The chord of one step is shorter than the arc (sin(x)/x), and the Grassmannian's
        # curvature shortens it further at larger radii; within 3 % for radius <= 0.5.
        assert np.all(np.abs(d / nominal - 1) < 0.03)
        assert d.max() - d.min() < 0.01 * nominal


@pytest.mark.parametrize("base", ["static", "smooth", "segments", "loop"])
def test_sparse_is_the_dense_trajectory_subsampled(base) -> None:
    # Proposition TB2: "sparse" keeps every stride-th frame of the dense base trajectory.
    T, stride = 5, 7
    sp = make_trajectory("sparse", 8, 2, T, rng=11, base=base, stride=stride, speed=0.03,
                         segment_length=9, period=13)
    dense = make_trajectory(base, 8, 2, (T - 1) * stride + 1, rng=11, speed=0.03,
                            segment_length=9, period=13)
    assert sp.truth.tobytes() == dense.truth[::stride].tobytes()
    np.testing.assert_array_equal(sp.segments, dense.segments[::stride])
    if base == "smooth":
        d = M.dist_geodesic(sp.truth[:-1], sp.truth[1:])
        np.testing.assert_allclose(d, stride * 0.03, atol=DIST_TOL, rtol=0)


# --------------------------------------------------------------------------- injectors
def test_iid_noise_has_the_stated_scale() -> None:
    # Proposition TB4: E ||D_t||_F^2 = sigma^2 r (n - r); for small sigma dist_proj ~ ||D_t||_F.
    n, r, sigma, T = 9, 3, 1e-4, 2000
    tr = make_trajectory("static", n, r, T, rng=2, drift=[IIDNoise(sigma)])
    ratio = np.mean(tr.deviation() ** 2) / (sigma**2 * r * (n - r))
    # 2000 frames x 18 coordinates: the chi-square mean has relative sd 1/sqrt(18000) ~ 0.75 %.
    assert abs(ratio - 1) < 0.04
    assert tr.corrupted.all() and tr.mask("iid").all()


def test_random_walk_accumulates_linearly_in_variance() -> None:
    # Proposition TB4: the walk's variance grows like t (each step adds sigma^2 r (n - r)).
    n, r, sigma = 8, 2, 1e-4
    dev2 = np.zeros(200)
    for seed in range(30):
        tr = make_trajectory("static", n, r, 200, rng=seed, drift=[RandomWalk(sigma)])
        dev2 += tr.deviation() ** 2 / 30
    expected = sigma**2 * r * (n - r) * np.arange(1, 201)
    for t in (49, 99, 199):
        assert 0.7 < dev2[t] / expected[t] < 1.3
    assert dev2[199] > 2.5 * dev2[49]


def test_random_walk_persists_after_its_frames() -> None:
    tr = make_trajectory("smooth", 8, 2, 40, rng=4, speed=0.02,
                         drift=[RandomWalk(0.01, frames=slice(10, 20))])
    dev = tr.deviation()
    assert tr.observed[:10].tobytes() == tr.truth[:10].tobytes()
    assert np.all(dev[10:] > 1e-4)
    # After the last step the transported walk keeps its norm: the deviation stays put.
    ev = tr.events[0]
    np.testing.assert_array_equal(ev.frames, np.arange(10, 40))
    np.testing.assert_allclose(M.dist_geodesic(tr.observed[20:], tr.truth[20:]),
                               M.dist_geodesic(tr.observed[19], tr.truth[19]), rtol=1e-9)


@pytest.mark.parametrize("scenario", ["static", "smooth", "loop"])
def test_bias_drift_grows_by_rate_per_frame(scenario) -> None:
    # Proposition TB4: on the k-th selected frame the offset is exactly rate * k radians.
    rate = 0.01
    tr = make_trajectory(scenario, 8, 3, 60, rng=6, speed=0.02,
                         drift=[BiasDrift(rate, frames=slice(10, 50))])
    d = M.dist_geodesic(tr.observed, tr.truth)
    np.testing.assert_allclose(d[10:50], rate * np.arange(1, 41), atol=DIST_TOL, rtol=0)
    assert tr.observed[:10].tobytes() == tr.truth[:10].tobytes()
    assert tr.observed[50:].tobytes() == tr.truth[50:].tobytes()


def test_bias_drift_given_direction_is_used() -> None:
    tr0 = make_trajectory("static", 6, 2, 5, rng=1)
    U = tr0.truth[0]
    H = M.project_tangent(U, np.arange(12.0).reshape(6, 2))
    tr = make_trajectory("static", 6, 2, 5, rng=1, drift=[BiasDrift(0.1, direction=H)])
    # observed_1 = exp(U, 0.2 H / ||H||): the log recovers the direction.
    L = M.log(U, tr.observed[1])
    np.testing.assert_allclose(L, 0.2 * H / np.linalg.norm(H), atol=1e-12)
    with pytest.raises(ValueError, match=r"drift\[0\]\.direction: expected a component tangent"):
        make_trajectory("static", 6, 2, 5, rng=1, drift=[BiasDrift(0.1, direction=U)])
    with pytest.raises(ValueError, match=r"drift\[0\]\.direction: expected a finite \(6, 2\)"):
        make_trajectory("static", 6, 2, 5, rng=1, drift=[BiasDrift(0.1, direction=np.ones(3))])


def test_burst_is_a_run_of_large_errors() -> None:
    tr = make_trajectory("smooth", 10, 3, 50, rng=8, speed=0.01,
                         drift=[IIDNoise(0.001), Burst(start=20, length=5, sigma=0.2)])
    dev = tr.deviation()
    burst = tr.mask("burst")
    np.testing.assert_array_equal(np.flatnonzero(burst), np.arange(20, 25))
    assert dev[burst].min() > 5 * dev[~burst].max()


def test_outliers_replace_frames() -> None:
    tr = make_trajectory("static", 10, 3, 1000, rng=9, drift=[Outliers(rate=0.1)])
    out = tr.mask("outlier")
    # Binomial(1000, 0.1): mean 100, sd 9.5; 5 sd either side.
    assert 50 < out.sum() < 150
    assert np.all(tr.deviation()[out] > 0.3)
    assert tr.observed[~out].tobytes() == tr.truth[~out].tobytes()
    near = make_trajectory("static", 10, 3, 10, rng=9, drift=[Outliers(frames=[3], sigma=0.01)])
    assert 0 < near.deviation()[3] < 0.2
    assert np.flatnonzero(near.corrupted).tolist() == [3]


def test_dropped_frames_hold_the_previous_state() -> None:
    tr = make_trajectory("smooth", 6, 2, 300, rng=10, speed=0.02,
                         drift=[IIDNoise(0.01), DroppedFrames(rate=0.2)])
    assert not tr.dropped[0]
    assert 20 < tr.dropped.sum() < 100
    for t in np.flatnonzero(tr.dropped):
        assert tr.observed[t].tobytes() == tr.observed[t - 1].tobytes()
    np.testing.assert_array_equal(tr.valid, ~tr.dropped)
    np.testing.assert_array_equal(tr.mask("dropped"), tr.dropped)
    first = make_trajectory("static", 6, 2, 5, rng=0, drift=[DroppedFrames(frames=[0, 1, 2])])
    assert first.dropped.tolist() == [False, True, True, False, False]


def test_dict_specs_equal_injector_classes() -> None:
    a = make_trajectory("smooth", 7, 2, 40, rng=12, drift=_all_drift())
    specs = [
        {"kind": "iid", "sigma": 0.01, "frames": slice(2, 6)},
        {"kind": "random_walk", "sigma": 0.005, "frames": slice(8, 12)},
        {"kind": "bias", "rate": 0.01, "frames": slice(14, 18)},
        {"kind": "burst", "start": 20, "length": 3, "sigma": 0.3},
        {"kind": "outlier", "frames": [24]},
        {"kind": "dropped", "frames": [26, 27]},
    ]
    b = make_trajectory("smooth", 7, 2, 40, rng=12, drift=specs)
    assert a.observed.tobytes() == b.observed.tobytes()
    assert [e.kind for e in b.events] == [s["kind"] for s in specs]
    assert set(INJECTORS) == {s["kind"] for s in specs}


def test_metadata_records_each_injector() -> None:
    tr = make_trajectory("smooth", 7, 2, 40, rng=12, drift=_all_drift())
    kinds = [e.kind for e in tr.events]
    assert kinds == ["iid", "random_walk", "bias", "burst", "outlier", "dropped"]
    frames_of = {e.kind: e.frames.tolist() for e in tr.events}
    assert frames_of["iid"] == [2, 3, 4, 5]
    assert frames_of["random_walk"] == list(range(8, 40))
    assert frames_of["bias"] == [14, 15, 16, 17]
    assert frames_of["burst"] == [20, 21, 22]
    assert frames_of["outlier"] == [24]
    assert frames_of["dropped"] == [26, 27]
    union = np.zeros(40, dtype=bool)
    for e in tr.events:
        union[e.frames] = True
    np.testing.assert_array_equal(tr.corrupted, union)
    assert tr.events[0].params["sigma"] == 0.01
    assert tr.params["scenario"] == "smooth" and len(tr.params["drift"]) == 6


def test_bad_arguments_name_themselves() -> None:
    cases = [
        (dict(T=0), ValueError, r"T: expected an int >= 1, got 0"),
        (dict(n=3, r=3), ValueError, r"n, r: expected integers with 1 <= r < n, got n=3, r=3"),
        (dict(T=2.5), TypeError, r"T: expected an int, got float"),
        (dict(speed=2.0), ValueError, r"speed: expected a finite number in \[0, 1.5708\]"),
        (dict(speed=float("nan")), ValueError, r"speed: expected a finite number"),
        (dict(period=1), ValueError, r"period: expected an int >= 2, got 1"),
        (dict(radius=0.0), ValueError, r"radius: expected a number in \(0, pi/2\]"),
        (dict(stride=0), ValueError, r"stride: expected an int >= 1, got 0"),
        (dict(base="sparse"), ValueError, r"base: expected one of"),
        (dict(drift={"kind": "iid"}), TypeError, r"drift: expected a sequence"),
        (dict(drift=[{"kind": "fog"}]), ValueError,
         r"drift\[0\]\.kind: expected one of 'iid', 'random_walk'"),
        (dict(drift=[{"kind": "iid", "sigma": 1, "rho": 2}]), ValueError,
         r"drift\[0\]: unknown fields \['rho'\]"),
        (dict(drift=[{"kind": "iid"}]), ValueError, r"drift\[0\]: .*sigma"),
        (dict(drift=[IIDNoise(-1.0)]), ValueError, r"drift\[0\]\.sigma: expected a finite"),
        (dict(drift=[IIDNoise(0.1, frames=[50])]), ValueError,
         r"drift\[0\]\.frames: expected frame indices in \[-10, 9\], got \[50, 50\]"),
        (dict(drift=[IIDNoise(0.1, frames=np.ones(3, bool))]), ValueError,
         r"drift\[0\]\.frames: expected a bool mask of shape \(10,\)"),
        (dict(drift=[Outliers(rate=1.5)]), ValueError, r"drift\[0\]\.rate: expected"),
        (dict(drift=[3.0]), TypeError, r"drift\[0\]: expected an injector"),
    ]
    for kw, exc, msg in cases:
        args = dict(scenario="smooth", n=5, r=2, T=10, rng=0)
        args.update(kw)
        with pytest.raises(exc, match=msg):
            make_trajectory(**args)
    tr = make_trajectory("static", 5, 2, 3, rng=0)
    with pytest.raises(ValueError, match=r"kind: expected one of"):
        tr.mask("fog")


def test_inputs_are_not_mutated() -> None:
    H = np.ones((6, 2))
    mask = np.zeros(10, dtype=bool)
    mask[3] = True
    idx = [1, 2]
    before = (H.copy(), mask.copy())
    make_trajectory("static", 6, 2, 10, rng=0,
                    drift=[BiasDrift(0.1, direction=H, frames=mask), IIDNoise(0.1, frames=idx)])
    np.testing.assert_array_equal(H, before[0])
    np.testing.assert_array_equal(mask, before[1])
    assert idx == [1, 2]


# --------------------------------------------------------------------------- frames
def _residual(F: np.ndarray, U: np.ndarray) -> np.ndarray:
    """Norm of the part of each frame's tokens outside span U, shape (T,)."""
    R = F - (F @ U) @ np.swapaxes(U, -1, -2)
    return np.linalg.norm(R, axis=(-2, -1))


@settings(max_examples=30)
@given(scenario=st.sampled_from(SCENARIOS), nr=dims, m_extra=st.integers(0, 5),
       seed=st.integers(0, 2**32 - 1))
def test_noise_free_tokens_lie_in_the_truth(scenario, nr, m_extra, seed) -> None:
    n, r = nr
    tr = make_trajectory(scenario, n, r, 8, rng=seed, stride=2)
    fr = frames(tr, r + m_extra, 0.0, rng=seed)
    assert fr.tokens.shape == (8, r + m_extra, n)
    assert np.all(_residual(fr.tokens, tr.truth) <= 1e-12 * np.linalg.norm(fr.tokens))
    assert fr.valid.all() and fr.token_mask.all()
    again = frames(tr, r + m_extra, 0.0, rng=seed)
    assert again.tokens.tobytes() == fr.tokens.tobytes()


def test_noise_has_the_stated_scale_and_source_observed_follows_the_drift() -> None:
    n, r, m, noise = 10, 3, 50, 0.1
    tr = make_trajectory("smooth", n, r, 200, rng=1, drift=[IIDNoise(0.3)])
    fr = frames(tr, m, noise, rng=2)
    # The part of the noise outside span U*(t) has E ||.||^2 = noise^2 m (n - r) per frame.
    ratio = np.mean(_residual(fr.tokens, tr.truth) ** 2) / (noise**2 * m * (n - r))
    assert abs(ratio - 1) < 0.03
    obs = frames(tr, m, 0.0, rng=2, source="observed")
    scale = np.linalg.norm(obs.tokens)
    assert np.all(_residual(obs.tokens, tr.observed) <= 1e-12 * scale)
    assert np.all(_residual(obs.tokens, tr.truth) > 0.1)
    np.testing.assert_array_equal(obs.truth, tr.truth)


def test_low_texture_confines_tokens_to_part_of_the_span() -> None:
    tr = make_trajectory("static", 8, 3, 6, rng=3)
    fr = frames(tr, 10, 0.0, rng=4, low_texture=LowTexture(frames=[1, 2], rank=1))
    np.testing.assert_array_equal(fr.low_texture, [False, True, True, False, False, False])
    for t in range(6):
        s = np.linalg.svd(fr.tokens[t], compute_uv=False)
        rank = int(np.sum(s > 1e-10 * s[0]))
        assert rank == (1 if fr.low_texture[t] else 3)
    U1 = tr.truth[1][:, :1]
    assert np.all(_residual(fr.tokens[1:3], np.stack([U1, U1])) < 1e-12)
    # Clean tokens of the other frames are unchanged by the option.
    plain = frames(tr, 10, 0.0, rng=4)
    assert plain.tokens[0].tobytes() == fr.tokens[0].tobytes()
    with pytest.raises(ValueError, match=r"low_texture.rank: expected 0 <= rank < r=3, got 3"):
        frames(tr, 10, 0.0, rng=4, low_texture={"rank": 3})


def test_occlusion_missing_and_replace() -> None:
    tr = make_trajectory("static", 8, 2, 5, rng=5)
    miss = frames(tr, 10, 0.0, rng=6, occlusion=Occlusion(frames=[2], fraction=0.35))
    assert miss.occluded.tolist() == [False, False, True, False, False]
    assert (~miss.token_mask).sum(axis=1).tolist() == [0, 0, 3, 0, 0]
    assert np.all(miss.tokens[2][~miss.token_mask[2]] == 0)
    rep = frames(tr, 10, 0.0, rng=6, occlusion={"frames": [2], "fraction": 0.5,
                                                  "mode": "replace"})
    assert rep.token_mask.all()
    res = np.linalg.norm(rep.tokens[2] - rep.tokens[2] @ tr.truth[2] @ tr.truth[2].T, axis=1)
    assert int(np.sum(res > 1e-3)) == 5
    with pytest.raises(ValueError,
                       match=r"occlusion.mode: expected one of 'missing', 'replace', got 'blur'"):
        frames(tr, 10, 0.0, occlusion={"mode": "blur"})
    with pytest.raises(ValueError, match=r"occlusion.fraction: expected a finite number"):
        frames(tr, 10, 0.0, occlusion={"fraction": 2.0})


def test_frames_with_fewer_tokens_than_the_rank() -> None:
    # Proposition TB17: m < r is for the model to accept (memory) or reject; the frames are
    # drawn by the same rule, so each one spans an m-dimensional part of span U*(t).
    tr = make_trajectory("smooth", 7, 3, 6, rng=0, speed=0.05)
    fr = frames(tr, 2, 0.0, rng=1)
    assert fr.tokens.shape == (6, 2, 7) and fr.m == 2
    inside = np.einsum("tmn,tnr,tkr->tmk", fr.tokens, tr.truth, tr.truth)
    assert np.abs(fr.tokens - inside).max() < 1e-14
    assert all(np.linalg.matrix_rank(F) == 2 for F in fr.tokens)


def test_frames_carry_the_update_mask() -> None:
    tr = make_trajectory("static", 6, 2, 8, rng=0, drift=[DroppedFrames(frames=[3, 4])])
    fr = frames(tr, 4, 0.01, rng=0)
    np.testing.assert_array_equal(fr.valid, tr.valid)
    assert fr.T == 8 and fr.m == 4


def test_frames_bad_arguments() -> None:
    tr = make_trajectory("static", 6, 3, 4, rng=0)
    with pytest.raises(ValueError, match=r"m: expected an int >= 1, got 0"):
        frames(tr, 0, 0.0)
    with pytest.raises(ValueError, match=r"noise: expected a finite number"):
        frames(tr, 4, -0.1)
    with pytest.raises(ValueError,
                       match=r"source: expected one of 'truth', 'observed', got 'dream'"):
        frames(tr, 4, 0.0, source="dream")
    with pytest.raises(TypeError, match=r"trajectory: expected a Trajectory"):
        frames(tr.truth, 4, 0.0)
    with pytest.raises(TypeError, match=r"occlusion: expected Occlusion"):
        frames(tr, 4, 0.0, occlusion=0.5)


# -------------------------------------------------------------------- the injector protocol
def test_a_new_injector_is_one_class() -> None:
    from dataclasses import dataclass

    from grassmann_ssr.trajectories import Drift, Injector

    @dataclass(frozen=True)
    class EveryThird:
        """Tangent noise on every third frame (a user's injector, not registered)."""

        sigma: float
        kind: str = "every_third"

        def apply(self, truth, drift: Drift, rng, name):
            idx = np.arange(0, truth.shape[0], 3)
            drift.tangent[idx] += M.random_tangent(truth[idx], rng=rng, scale=self.sigma)
            drift.touched[idx] = True
            return idx

    inj = EveryThird(0.05)
    assert isinstance(inj, Injector)
    tr = make_trajectory("smooth", 6, 2, 10, rng=4, drift=[IIDNoise(0.0), inj])
    assert tr.corrupted.tolist() == [t % 3 == 0 for t in range(10)]
    assert tr.mask("every_third").tolist() == tr.corrupted.tolist()
    assert tr.events[1].params == {"sigma": 0.05, "kind": "every_third"}
    hit = np.arange(10) % 3 == 0
    np.testing.assert_array_equal(tr.observed[~hit], tr.truth[~hit])
    assert np.all(tr.deviation()[hit] > 1e-2)
    # The same noise as the built-in i.i.d. injector on the same frames and child seed.
    ref = make_trajectory("smooth", 6, 2, 10, rng=4,
                          drift=[IIDNoise(0.0), IIDNoise(0.05, frames=slice(0, None, 3))])
    np.testing.assert_array_equal(tr.observed, ref.observed)


def test_a_still_random_walk_draws_nothing():
    # sigma = 0 returns before drawing: the injector's generator is left as it was.
    from grassmann_ssr.trajectories import Drift

    truth = make_trajectory("smooth", 6, 2, 12, rng=0).truth
    rng = np.random.default_rng(5)
    state = rng.bit_generator.state
    drift = Drift.none(truth)
    touched = RandomWalk(0.0).apply(truth, drift, rng, "drift[0]")
    assert touched.size == 0 and touched.dtype == np.int64
    assert rng.bit_generator.state == state
    assert not drift.touched.any() and not drift.tangent.any()
    # A moving walk still draws its steps, and touches every frame from its first one on.
    touched = RandomWalk(0.01, frames=[4, 7]).apply(truth, drift, rng, "drift[0]")
    np.testing.assert_array_equal(touched, np.arange(4, 12))
    assert rng.bit_generator.state != state

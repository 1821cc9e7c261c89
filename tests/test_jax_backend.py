"""The JAX backend against the NumPy oracle (grassmann_ssr.selfexpr), case by case.

Every canonical case of the kit runs numpy -> jax -> numpy through
grassmann_ssr.oracle.check (one test id per case, from one run of the kit), and
the functional forms agree with one another: jit with eager, lax.scan with a
Python loop, vmap with per-sample steps. Two deliberately broken ports (the
paper's window of k + 1 states; float32 arithmetic inside a float64 backend)
fail the kit.

Compiling is the cost here (about a second per configuration on a loaded
2-core machine): the jitted functions are made once at module level and the
sequences are the kit's own short ones, so that every shape and configuration
compiles once.
"""

from __future__ import annotations

import inspect
import re
import warnings
from operator import attrgetter
from pathlib import Path

import numpy as np
import pytest

jax = pytest.importorskip("jax")
jax.config.update("jax_enable_x64", True)  # the float64 cases; float32 stays float32 (tested)

import jax.numpy as jnp  # noqa: E402

from grassmann_ssr import oracle, selfexpr  # noqa: E402
from grassmann_ssr.jax_backend import (  # noqa: E402
    SSRConfig,
    SSRState,
    StatefulSSR,
    init,
    oracle_adapters,
    ordered_window,
    reset,
    step,
)

ROOT = Path(__file__).resolve().parents[1]
CASES = list(oracle.canonical_cases())
BY_NAME = {c.name: c for c in CASES}
TO_BACKEND, TO_NUMPY = oracle_adapters()

# Made once: jax.jit caches by function, so every test below shares the compiled
# programs of a configuration and shape (no donation: the tests reuse states).
BATCH_STEP = jax.jit(jax.vmap(step))
ONE_STEP = jax.jit(step)
BATCH_RESET = jax.jit(reset)


def _check(factory, cases, **kw) -> oracle.Report:
    return oracle.check(factory, cases, to_backend=TO_BACKEND, to_numpy=TO_NUMPY, **kw)


def _leaves_equal(a: SSRState, b: SSRState) -> bool:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(
        x.dtype == y.dtype and np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
        for x, y in zip(la, lb, strict=True))


def _inputs(case: oracle.Case, t: int):
    x = TO_BACKEND(case.states[t], case.dtype)
    m = None if case.masks is None else TO_BACKEND(case.masks[t], "bool")
    r = None if case.resets is None else TO_BACKEND(case.resets[t], "bool")
    return x, m, r


def _rel(a, b) -> float:
    """Largest difference relative to the largest magnitude (float64 on the host)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


# --------------------------------------------------------------------------- oracle kit


@pytest.fixture(scope="module")
def kit_report() -> oracle.Report:
    """One run of the kit over every canonical case (the cost of this module)."""
    return _check(StatefulSSR, CASES, raise_on_failure=False)


@pytest.mark.parametrize("case", CASES, ids=attrgetter("name"))
def test_canonical_case_passes_the_oracle(kit_report, case) -> None:
    # Outputs, weights in age order and degenerate counts within the kit's tolerance
    # for the case's dtype, the input left alone.
    (res,) = [r for r in kit_report.results if r.name == case.name]
    assert res.passed, f"\n{oracle.Report((res,))}"


def test_the_kit_compared_everything(kit_report) -> None:
    assert kit_report.passed and len(kit_report.results) == len(CASES)
    assert all(r.weight_error is not None and r.degenerate_ok for r in kit_report.results)
    assert not any(r.mutated for r in kit_report.results)
    worst = kit_report.worst()
    print("\nworst error per dtype (JAX, CPU):", {k: f"{v:.2e}" for k, v in worst.items()})
    for dtype, tol in oracle.TOLERANCES.items():
        assert worst[dtype] <= tol, dtype


@pytest.mark.parametrize(("dtype", "u"), [("bfloat16", 2.0**-8), ("float16", 2.0**-11)])
def test_half_precision_tolerances_are_needed_and_met(kit_report, dtype, u) -> None:
    # As for torch (Proposition BK5): the half precisions round for real, beyond the
    # float32 bound, and stay within 8u; the output rounding alone is of order u.
    worst = kit_report.worst()[dtype]
    assert oracle.TOLERANCES["float32"] < worst <= 8 * u == oracle.TOLERANCES[dtype]
    assert max(r.state_error for r in kit_report.results if r.dtype == dtype) >= u / 4


# --------------------------------------------------------------------------- broken ports


class WindowOfKPlusOne(StatefulSSR):
    """The paper's W_t = [t-k, ..., t] read literally: k + 1 states (weights of the last k
    reported, so that the shapes are right and only the numbers can give it away)."""

    def __init__(self, window: int = 8, **kw) -> None:
        super().__init__(window + 1, **kw)

    @property
    def last_weights(self):
        return super().last_weights[..., 1:]


class Float32InsideFloat64(StatefulSSR):
    """Takes float64 states but computes in float32 (the silent downcast of JAX without
    jax_enable_x64, or a cast left in a port)."""

    def step(self, states, mask=None):
        if states.dtype == jnp.float64:
            return super().step(states.astype(jnp.float32), mask).astype(jnp.float64)
        return super().step(states, mask)


def _longest_run(case: oracle.Case) -> int:
    """Most states any sample receives without a reset in between (masked frames skipped)."""
    T, B = case.states.shape[:2]
    run, best = np.zeros(B, dtype=int), 0
    for t in range(T):
        if case.resets is not None:
            run[case.resets[t]] = 0
        run += True if case.masks is None else case.masks[t]
        best = max(best, int(run.max()))
    return best


# Every group of cases (warm-up, window 1, masks, resets, degenerate rows, long runs),
# few enough that their compiles stay cheap: the variant has its own windows.
_BROKEN_WINDOW_CASES = [
    "grid-dot-state-corrected-float64", "grid-cosine-state-raw-bfloat16",
    "warmup-cosine-token-float64", "window1-exclude-self-softmax-float64",
    "exclude-self-corrected-dot-state-float64", "degenerate-negative-sum-state-raw-float64",
    "reset-mask-softmax-token-float32", "long-dot-state-corrected-float32",
]


def test_a_window_of_k_plus_one_states_is_caught() -> None:
    cases = [BY_NAME[n] for n in _BROKEN_WINDOW_CASES]
    report = _check(WindowOfKPlusOne, cases, raise_on_failure=False)
    failing = {r.name for r in report.failures}
    # Exactly the cases in which some sample gets more than k states between resets
    # (the (k+1)-th then stays in the wrong window); warm-up alone cannot tell.
    longer = {c.name for c in cases if _longest_run(c) > c.ssr_kwargs["window"]}
    assert failing == longer
    assert failing == set(_BROKEN_WINDOW_CASES) - {"warmup-cosine-token-float64"}
    res = {r.name: r for r in report.results}
    for n in failing - {"grid-cosine-state-raw-bfloat16"}:  # far beyond rounding
        assert max(res[n].state_error, res[n].weight_error) > 1e3 * res[n].tolerance, n
    # The frozen configuration's outputs are right either way (copies of S_0): only
    # the weights give the wrong window away, which is why the kit compares them.
    frozen = res["exclude-self-corrected-dot-state-float64"]
    assert frozen.state_error <= frozen.tolerance < frozen.weight_error
    with pytest.raises(AssertionError, match=r"out of tolerance: grid-dot-state-corrected"):
        _check(WindowOfKPlusOne, cases[:1])


def test_float32_arithmetic_inside_a_float64_backend_is_caught() -> None:
    # Exactly the float64 cases fail (at about 1e-7, far above 1e-12); the others pass.
    report = _check(Float32InsideFloat64, CASES, raise_on_failure=False)
    failing = {r.name for r in report.failures}
    assert failing == {c.name for c in CASES if c.dtype == "float64"}
    assert min(r.state_error for r in report.failures) > 1e3 * oracle.TOLERANCES["float64"]


def test_float64_without_x64_is_refused_not_silently_float32() -> None:
    # Without jax_enable_x64, jnp.asarray(a, dtype="float64") gives float32 with a
    # warning; the adapter and init refuse instead, naming the flag.
    with jax.enable_x64(False):
        with pytest.raises(ValueError, match=r"dtype: float64 needs jax_enable_x64"):
            TO_BACKEND(np.ones(2), "float64")
        with pytest.raises(ValueError, match=r"dtype: float64 needs jax_enable_x64"):
            init((2, 3), "float64")
        s = init((2, 3), "float32")  # float32 itself works in either mode
        s, y = ONE_STEP(s, jnp.ones((2, 3), jnp.float32))
        assert y.dtype == jnp.float32


# --------------------------------------------------------------------------- jit, scan, vmap

_TRANSFORM_CASES = [
    "reset-mask-cosine-token-float64", "mask-softmax-state-float32",
    "degenerate-negative-sum-token-corrected-float64", "grid-dot-state-raw-bfloat16",
]


def _loop(case: oracle.Case, batch_step, batch_reset):
    state = init(case.states.shape[1:], case.dtype, **case.ssr_kwargs)
    ys = []
    for t in range(case.states.shape[0]):
        x, m, r = _inputs(case, t)
        if r is not None:
            state = batch_reset(state, r)
        state, y = batch_step(state, x, m)
        ys.append(y)
    return state, jnp.stack(ys)


@pytest.mark.parametrize("name", _TRANSFORM_CASES[:2])
def test_jit_equals_eager(name) -> None:
    # The jitted step and the eager one (op by op, as JAX runs without jit) compute
    # the same states; XLA may fuse, so the comparison is to a few units of rounding.
    case = BY_NAME[name]
    s_jit, y_jit = _loop(case, BATCH_STEP, BATCH_RESET)
    s_eager, y_eager = _loop(case, jax.vmap(step), reset)
    tol = 16 * float(jnp.finfo(case.dtype).eps)
    assert _rel(y_jit, y_eager) <= tol
    assert _rel(s_jit.last_weights, s_eager.last_weights) <= tol
    assert np.array_equal(s_jit.count, s_eager.count)
    assert np.array_equal(s_jit.n_degenerate, s_eager.n_degenerate)


@pytest.mark.parametrize("name", _TRANSFORM_CASES)
def test_scan_equals_a_python_loop(name) -> None:
    # The whole case in one lax.scan (masks and pure resets inside the scanned body)
    # equals the loop of jitted steps, state and outputs.
    case = BY_NAME[name]
    T, B = case.states.shape[:2]
    xs = TO_BACKEND(case.states, case.dtype)
    ms = TO_BACKEND(np.ones((T, B), bool) if case.masks is None else case.masks, "bool")
    rs = TO_BACKEND(np.zeros((T, B), bool) if case.resets is None else case.resets, "bool")

    def body(state, inp):
        x, m, r = inp
        state = reset(state, r)
        return jax.vmap(step)(state, x, m)

    start = init(case.states.shape[1:], case.dtype, **case.ssr_kwargs)
    s_scan, y_scan = jax.jit(lambda s, inp: jax.lax.scan(body, s, inp))(start, (xs, ms, rs))
    s_loop, y_loop = _loop(case, BATCH_STEP, BATCH_RESET)
    tol = 16 * float(jnp.finfo(case.dtype).eps)
    assert y_scan.shape == (T, *case.states.shape[1:]) and y_scan.dtype == xs.dtype
    assert _rel(y_scan, y_loop) <= tol
    assert _rel(s_scan.window, s_loop.window) <= tol
    assert np.array_equal(s_scan.count, s_loop.count) and np.array_equal(s_scan.pos, s_loop.pos)
    assert np.array_equal(s_scan.n_degenerate, s_loop.n_degenerate)


@pytest.mark.parametrize("name", _TRANSFORM_CASES[:2])
def test_vmap_equals_per_sample_steps(name) -> None:
    # vmap over the batch equals each sample stepped alone with its own state.
    case = BY_NAME[name]
    T, B = case.states.shape[:2]
    batch, _ = _loop(case, BATCH_STEP, BATCH_RESET)
    ys = np.stack([np.asarray(TO_NUMPY(y)) for y in _loop(case, BATCH_STEP, BATCH_RESET)[1]])
    tol = 16 * float(jnp.finfo(case.dtype).eps)
    for b in range(B):
        s = init(case.states.shape[2:], case.dtype, **case.ssr_kwargs)
        for t in range(T):
            x, m, r = _inputs(case, t)
            if r is not None and bool(r[b]):
                s = reset(s)
            s, y = ONE_STEP(s, x[b], None if m is None else m[b])
            assert _rel(y, ys[t, b]) <= tol, (b, t)
        one = jax.tree.map(lambda leaf, b=b: leaf[b], batch)
        assert _rel(s.window, one.window) <= tol
        assert int(s.count) == int(one.count) and int(s.pos) == int(one.pos)


def test_a_jitted_step_is_traced_once_per_shape() -> None:
    # No Python-side state and no per-step retrace: a counter in the traced function
    # moves once per shape (and per mask/no-mask), not once per step.
    traces = []

    def counted(state, x, mask):
        traces.append(x.shape)
        return jax.vmap(step)(state, x, mask)

    f = jax.jit(counted)
    rng = np.random.default_rng(0)
    state = init((2, 3, 4), "float32", window=3)
    for _ in range(6):
        state, _ = f(state, jnp.asarray(rng.standard_normal((2, 3, 4)), jnp.float32), None)
    assert len(traces) == 1
    mask = jnp.array([True, False])
    for _ in range(4):
        state, _ = f(state, jnp.asarray(rng.standard_normal((2, 3, 4)), jnp.float32), mask)
    assert len(traces) == 2
    # The counter can move: another shape is another trace.
    other = init((2, 3, 5), "float32", window=3)
    f(other, jnp.zeros((2, 3, 5), jnp.float32), None)
    assert len(traces) == 3


def test_step_and_reset_are_pure() -> None:
    # The same call twice gives the same result, and the state given is left as it was.
    rng = np.random.default_rng(1)
    s0 = init((2, 4, 3), "float64", window=3, affinity="softmax")
    xs = jnp.asarray(rng.standard_normal((4, 2, 4, 3)) + 1.0)
    for x in xs[:3]:
        s0, _ = BATCH_STEP(s0, x, None)
    before = jax.tree.map(np.array, s0)
    s1, y1 = BATCH_STEP(s0, xs[3], None)
    s2, y2 = BATCH_STEP(s0, xs[3], None)
    assert np.array_equal(y1, y2) and _leaves_equal(s1, s2)
    assert _leaves_equal(s0, jax.tree.map(jnp.asarray, before))
    r = reset(s0, jnp.array([True, False]))
    assert _leaves_equal(s0, jax.tree.map(jnp.asarray, before))
    assert r.count.tolist() == [0, 3] and not np.asarray(r.window[0]).any()
    assert np.array_equal(r.window[1], s0.window[1])


# --------------------------------------------------------------------------- masks, windows


def test_masked_sample_is_not_stepped_and_reset_empties_its_window() -> None:
    rng = np.random.default_rng(5)
    xs = jnp.asarray(rng.standard_normal((5, 3, 4, 5)) + 1.0)
    s = init((3, 4, 5), "float64", window=3)
    for x in xs[:3]:
        s, _ = BATCH_STEP(s, x, None)
    s_m, y = BATCH_STEP(s, xs[3], jnp.array([True, True, False]))
    assert np.array_equal(y[2], xs[3, 2])  # its output is its input
    one = jax.tree.map(lambda leaf: leaf[2], s)
    assert _leaves_equal(jax.tree.map(lambda leaf: leaf[2], s_m), one)  # untouched
    s_r = reset(s_m, jnp.array([False, True, False]))
    assert s_r.count.tolist() == [3, 0, 3]
    _, y = BATCH_STEP(s_r, xs[4], None)
    assert np.array_equal(y[1], xs[4, 1])  # a window of one passes the state through


def test_window_in_age_order_equals_selfexpr_window() -> None:
    rng = np.random.default_rng(3)
    x = rng.standard_normal((11, 2, 4, 3)) + 1.0
    s = init((2, 4, 3), "float64", window=4)
    ref = [selfexpr.SSR(window=4), selfexpr.SSR(window=4)]
    for t in range(11):
        s, _ = BATCH_STEP(s, jnp.asarray(x[t]), None)
        got = np.asarray(jax.vmap(ordered_window)(s))
        for b in range(2):
            ref[b].step(x[t, b])
            want = ref[b].window_states()
            k = want.shape[0]
            assert int(s.count[b]) == k
            np.testing.assert_allclose(got[b, -k:], want, rtol=1e-13, atol=0)
            assert not got[b, :-k].any()


@pytest.mark.parametrize(("dtype", "acc"), [("float64", "float64"), ("float32", "float32"),
                                            ("bfloat16", "float32"), ("float16", "float32")])
def test_dtype_policy(dtype, acc) -> None:
    # The window and the output keep the input dtype (float32 stays float32 with x64
    # on); weights and squared norms accumulate in float32 (float64 for float64).
    s = init((2, 3, 4), dtype, window=3, granularity="token")
    x = jnp.ones((2, 3, 4), dtype)
    s, _ = BATCH_STEP(s, x, None)
    s, y = BATCH_STEP(s, 2 * x, None)
    assert y.dtype == jnp.dtype(dtype) and s.window.dtype == jnp.dtype(dtype)
    assert s.last_weights.dtype == jnp.dtype(acc) and s.sqnorm.dtype == jnp.dtype(acc)
    assert s.count.dtype == jnp.int32 and s.last_weights.shape == (2, 3, 3)
    np.testing.assert_allclose(np.asarray(s.last_weights[..., -2:].sum(-1)), 1.0, rtol=1e-6)


def test_donated_step_equals_the_plain_one() -> None:
    # Donation (the in-place window write) changes where the result lives, not what it is.
    rng = np.random.default_rng(4)
    xs = jnp.asarray(rng.standard_normal((6, 1, 8, 8)), jnp.float32)
    donating = jax.jit(jax.vmap(step), donate_argnums=0)
    a = init((1, 8, 8), "float32", window=4)
    b = init((1, 8, 8), "float32", window=4)
    for x in xs:
        a, ya = donating(a, x, None)
        b, yb = BATCH_STEP(b, x, None)
        assert np.array_equal(ya, yb)
    assert _leaves_equal(a, b)


# --------------------------------------------------------------------------- validation

_BAD_OPTIONS = [
    {"temperature": np.inf}, {"temperature": -np.inf}, {"temperature": np.nan},
    {"temperature": "abc"}, {"temperature": 0}, {"temperature": -1.0},
    {"temperature": [1.0]}, {"window": 0}, {"window": -3}, {"window": 2.5},
    {"window": True}, {"window": np.bool_(True)}, {"window": "4"},
    {"exclude_self": "False"}, {"exclude_self": 0}, {"exclude_self": None},
    {"feed": "both"}, {"granularity": "pixel"},
]


@pytest.mark.parametrize("kwargs", _BAD_OPTIONS)
def test_options_are_rejected_exactly_as_by_the_oracle(kwargs) -> None:
    with pytest.raises((TypeError, ValueError)) as ref:
        selfexpr.SSR(**kwargs)
    for make in (SSRConfig, StatefulSSR, lambda **kw: init((2, 3), "float32", **kw)):
        with pytest.raises(ref.type) as got:
            make(**kwargs)
        assert str(got.value) == str(ref.value)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"affinity": "lsr"}, r"affinity: expected one of 'dot', 'softmax', 'cosine', got 'lsr'"),
    ({"combine": "projector"}, r"combine: expected one of 'linear', got 'projector'"),
])
def test_options_the_oracle_has_and_this_backend_lacks(kwargs, match) -> None:
    # The torch backend's messages (tests/test_torch_backend.py pins the same text).
    with pytest.raises(ValueError, match=match):
        SSRConfig(**kwargs)


@pytest.mark.parametrize("kwargs", [{"window": np.int64(4)}, {"exclude_self": np.bool_(True)},
                                    {"temperature": np.float32(2.5)}, {"temperature": 3}])
def test_options_accepted_by_the_oracle_are_accepted(kwargs) -> None:
    cfg = SSRConfig(affinity="softmax", feed="raw", **kwargs)
    ref = selfexpr.SSR(affinity="softmax", feed="raw", **kwargs)
    assert type(cfg.window) is int and cfg.window == ref.window
    assert cfg.exclude_self == ref.exclude_self and cfg.temperature == ref.temperature
    assert hash(cfg) == hash(SSRConfig(affinity="softmax", feed="raw", **kwargs))


def test_options_follow_the_oracle_order_and_defaults() -> None:
    oracle_params = inspect.signature(selfexpr.SSR).parameters
    for fn in (SSRConfig, StatefulSSR, init):
        ours = inspect.signature(fn).parameters
        shared = [p for p in ours if p in oracle_params]
        assert shared == ["window", "affinity", "combine", "feed", "temperature",
                          "exclude_self", "granularity"], fn
        assert shared == [p for p in oracle_params if p in ours]
        for name in shared:
            assert ours[name].default == oracle_params[name].default, (fn, name)
            if name != "window":
                assert ours[name].kind is inspect.Parameter.KEYWORD_ONLY, (fn, name)


def test_bad_steps_are_rejected() -> None:
    s = init((2, 3), "float32", window=2)
    with pytest.raises(TypeError, match=r"x: expected a floating array, got dtype int32"):
        step(s, jnp.ones((2, 3), jnp.int32))
    with pytest.raises(ValueError, match=r"x: expected shape \(2, 3\) and dtype float32 .*"
                                         r"got \(2, 4\) and float32"):
        step(s, jnp.ones((2, 4), jnp.float32))
    with pytest.raises(ValueError, match=r"got \(2, 3\) and float64"):
        step(s, jnp.ones((2, 3), jnp.float64))
    with pytest.raises(ValueError, match=r"mask: expected one value for the sample"):
        step(s, jnp.ones((2, 3), jnp.float32), jnp.array([True, False]))
    with pytest.raises(TypeError, match=r"state: expected an SSRState \(from init\), got dict"):
        step({}, jnp.ones((2, 3), jnp.float32))
    batch = init((4, 2, 3), "float32")
    with pytest.raises(ValueError, match=r"got a batch of \(4,\); step a batch with "
                                         r"jax.vmap\(step\)"):
        step(batch, jnp.ones((2, 3), jnp.float32))
    with pytest.raises(ValueError, match=r"where: expected a bool of shape \(4,\)"):
        reset(batch, jnp.array([True, False]))
    for shape in [(3,), (2, 0), (2, 3.0), "23"]:
        with pytest.raises(ValueError, match=r"shape: expected \(\*batch, N, D\)"):
            init(shape)
    with pytest.raises(TypeError, match=r"dtype: expected a floating dtype, got int32"):
        init((2, 3), "int32")


def test_the_stateful_wrapper_checks_like_torch() -> None:
    ssr = StatefulSSR(window=3)
    ssr.reset([0])  # nothing stored: a no-op
    with pytest.raises(RuntimeError, match=r"count: not available before the first step"):
        _ = ssr.count
    with pytest.raises(ValueError, match=r"states: expected shape \(B, N, D\), got \(2, 3\)"):
        ssr.step(jnp.ones((2, 3), jnp.float32))
    x = jnp.ones((2, 3, 4), jnp.float32)
    ssr.step(x)
    with pytest.raises(ValueError, match=r"mask: expected 2 elements \(one per sample\)"):
        ssr.step(x, jnp.ones(3, bool))
    with pytest.raises(ValueError, match=r"states: expected 2 samples"):
        ssr.step(jnp.ones((3, 3, 4), jnp.float32))
    for bad in ([5], [-1], np.array([2])):
        with pytest.raises(ValueError, match=r"indices: expected sample indices in \[0, 2\)"):
            ssr.reset(bad)
    with pytest.raises(ValueError, match=r"indices: expected a bool mask of shape \(2,\)"):
        ssr.reset(np.ones(3, bool))
    with pytest.raises(TypeError, match=r"indices: expected ints or a bool mask, got dtype "):
        ssr.reset([0.0])
    assert ssr.count.tolist() == [1, 1]  # the refused calls left no trace
    ssr.reset(np.array([False, True]))
    assert ssr.count.tolist() == [1, 0]


def test_frozen_output_configuration_warns_like_the_oracle() -> None:
    with pytest.warns(UserWarning, match=r"exclude_self=True and feed='corrected'"):
        init((2, 3), window=3, exclude_self=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        init((2, 3), window=3, exclude_self=True, feed="raw")


# --------------------------------------------------------------------------- docs

_SCI = re.compile(r"\$([\d.]+) \\times 10\^\{(-?\d+)\}\$")


def _docs_section(title: str) -> str:
    text = (ROOT / "docs" / "backends.md").read_text(encoding="utf-8")
    start = text.index(title)
    return text[start:text.index("\n## ", start)]


def test_docs_quote_the_measured_worst_errors(kit_report) -> None:
    # The table of Section 6 against this run: within a factor of 2 (another CPU may
    # round the last bits differently; the quoted value must not be stale).
    section = _docs_section("## 6. The JAX backend")
    rows = re.findall(r"^\| (float64|float32|bfloat16|float16) \|.*\| (.+) \|$", section, re.M)
    assert {d for d, _ in rows} == set(oracle.DTYPES)
    worst = kit_report.worst()
    for dtype, cell in rows:
        m = _SCI.search(cell)
        assert m, cell
        quoted = float(m[1]) * 10.0 ** int(m[2])
        assert worst[dtype] / 2 <= quoted <= 2 * worst[dtype], (dtype, quoted, worst[dtype])
    # ... and the number of compiles the kit costs a jitted backend (Section 7).
    keys = {(tuple(sorted(c.ssr_kwargs.items())), c.dtype, c.states.shape[1:],
             c.masks is None) for c in CASES}
    n = re.search(r"canonical cases hold\s+(\d+) distinct", _docs_section("## 7. Adding"))
    assert n and int(n[1]) == len(keys)


def test_docs_failing_report_is_the_kits_output() -> None:
    # The failing report shown in Section 7 is what the kit prints for the broken port.
    section = _docs_section("## 7. Adding a backend")
    block = re.search(r"```text\n(case .*?)```", section, re.S)
    assert block, "docs/backends.md: the failing report of Section 7 is missing"
    lines = block[1].strip().splitlines()
    names = [line.split()[0] for line in lines[1:]]
    report = _check(WindowOfKPlusOne, [BY_NAME[n] for n in names], raise_on_failure=False)
    assert lines == str(report).splitlines()



def test_docs_guide_snippet_runs() -> None:
    # The worked example of "Adding a backend" in docs/backends.md runs as written.
    text = (ROOT / "docs" / "backends.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    guide = [b for b in blocks if "StatefulSSR" in b and "oracle.check" in b]
    assert guide, "docs/backends.md: the JAX example of the guide is missing"
    namespace: dict = {}
    exec(compile(guide[0], "docs/backends.md", "exec"), namespace)
    assert namespace["report"].passed

"""The PyTorch backend against the NumPy oracle (grassmann_ssr.selfexpr), case by case.

Every comparison runs numpy -> torch -> numpy through grassmann_ssr.oracle.check,
whose reference is selfexpr.SSR per sample in float64. One parametrized
fixture runs each test on every installed device (cpu; cuda when available).
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from grassmann_ssr import oracle, selfexpr  # noqa: E402
from grassmann_ssr.torch_backend import TorchSSR, oracle_adapters, ssr_step  # noqa: E402
from strategies import seeds  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
U_BF16 = 2.0**-8  # unit roundoff of bfloat16 (8-bit significand)


def _devices() -> list[str]:
    return ["cpu", *(["cuda"] if torch.cuda.is_available() else [])]


@pytest.fixture(params=_devices())
def device(request) -> str:
    return request.param


def _check(cases, device, **kw):
    to_backend, to_numpy = oracle_adapters(device)
    return oracle.check(TorchSSR, cases, to_backend=to_backend, to_numpy=to_numpy, **kw)


def _case(seed, *, T, B, N, D, dtype, kw, masked=False, resets=False, special=None):
    """A random case on a slowly moving trajectory, built here from the seed."""
    rng = np.random.default_rng(seed)
    # Entries of the common component have magnitude >= 0.5, so that dot rows
    # are positive and well conditioned (degenerate rows are built on purpose).
    base = rng.choice([-1.0, 1.0], (1, B, N, D)) * (0.5 + rng.random((1, B, N, D)))
    s = base + 0.1 * rng.standard_normal((T, B, N, D)) + 0.05 * np.cumsum(
        rng.standard_normal((T, B, N, D)), axis=0) / np.sqrt(T)
    # Any scale (an exact power of 2); float16 (max 65504, normal from 6e-5) a narrower one.
    s = s * 2.0 ** (rng.integers(-4, 5) if dtype == "float16" else rng.integers(-20, 21))
    if special == "zero" and T > 1:
        s[rng.integers(T), rng.integers(B)] = 0.0
    if special == "negative" and T > 1:
        t = int(rng.integers(1, T))
        s[t] = -s[t - 1] / 3.0  # row sum -2/9 |S|^2 (a window of two) or a positive one
    m = rng.random((T, B)) < 0.7 if masked else None
    r = rng.random((T, B)) < 0.15 if resets else None
    return oracle.Case(f"hypothesis-{seed}", dtype, kw, oracle.round_to_dtype(s, dtype), m, r)


# --------------------------------------------------------------------------- oracle kit


def test_canonical_cases_pass_the_oracle(device) -> None:
    # Every canonical case within its dtype's tolerance: outputs, weights in age
    # order and the degenerate-row counts (check raises, naming the cases, if not).
    report = _check(None, device)
    assert report.passed
    worst = report.worst()
    assert worst["float64"] <= 1e-12 and worst["float32"] <= 1e-5
    assert worst["bfloat16"] <= oracle.TOLERANCES["bfloat16"]
    print("\nworst error per dtype:", {k: f"{v:.2e}" for k, v in worst.items()})
    # Weights and counts were compared, not skipped.
    assert all(r.weight_error is not None and r.degenerate_ok for r in report.results)


def test_bfloat16_tolerance_is_needed_and_met(device) -> None:
    # bfloat16 rounds for real (its errors exceed the float32 bound), and stays
    # within 8u (u = 2^-8), the stated bound for a window of 8 or fewer states.
    cases = [c for c in oracle.canonical_cases() if c.dtype == "bfloat16"]
    report = _check(cases, device)
    worst = report.worst()["bfloat16"]
    assert worst > oracle.TOLERANCES["float32"]
    assert worst <= 8 * U_BF16 == oracle.TOLERANCES["bfloat16"]
    # The output rounding alone is up to u: the measured error is of that order.
    assert max(r.state_error for r in report.results) >= U_BF16 / 4


_KINDS = st.sampled_from(("dot", "softmax", "cosine"))


@given(
    seed=seeds(),
    window=st.integers(1, 6),
    kind=_KINDS,
    granularity=st.sampled_from(("state", "token")),
    feed=st.sampled_from(("corrected", "raw")),
    exclude_self=st.booleans(),
    dtype=st.sampled_from(oracle.DTYPES),
    T=st.integers(1, 14),
    B=st.integers(1, 3),
    N=st.integers(1, 4),
    D=st.integers(1, 6),
    masked=st.booleans(),
    resets=st.booleans(),
    special=st.sampled_from((None, "zero", "negative")),
)
def test_random_windows_match_selfexpr(
    seed, window, kind, granularity, feed, exclude_self, dtype, T, B, N, D, masked, resets,
    special,
) -> None:
    # Hypothesis: any window, option, shape, mask and reset pattern; float64
    # within 1e-12, float32 within 1e-5, bfloat16 within 2^-5 (relative).
    if special == "negative":
        kind, window = "dot", 2  # the negative-sum row is built for a window of two
    kw = {"window": window, "affinity": kind, "granularity": granularity, "feed": feed,
          "exclude_self": exclude_self}
    case = _case(seed, T=T, B=B, N=N, D=D, dtype=dtype, kw=kw, masked=masked, resets=resets,
                 special=special)
    (res,) = _check([case], "cpu").results
    assert res.state_error <= oracle.TOLERANCES[dtype]
    assert res.weight_error is not None and res.weight_error <= oracle.TOLERANCES[dtype]
    assert res.degenerate_ok


def test_window_in_age_order_equals_selfexpr_window(device) -> None:
    # The ring order differs from the oracle's oldest-first order; after
    # reordering the stored states are the oracle's, through warm-up and wrap.
    rng = np.random.default_rng(3)
    x = rng.standard_normal((11, 2, 4, 3)) + 1.0
    ssr = TorchSSR(window=4)
    ref = [selfexpr.SSR(window=4), selfexpr.SSR(window=4)]
    for t in range(11):
        ssr.step(torch.as_tensor(x[t], device=device))
        for b in range(2):
            ref[b].step(x[t, b])
        got = ssr.ordered_window().cpu().numpy()
        for b in range(2):
            want = ref[b].window_states()
            k = want.shape[0]
            assert int(ssr.count[b]) == k
            np.testing.assert_allclose(got[-k:, b], want, rtol=1e-13, atol=0)
            assert not got[:-k, b].any()  # empty slots during warm-up


# --------------------------------------------------------------------------- masks, resets


def test_masked_sample_is_not_stepped(device) -> None:
    # CUT3R's m = 0: the sample's output is its input, its window, counters and
    # weights are untouched; the other samples step as they would alone.
    rng = np.random.default_rng(5)
    x = torch.as_tensor(rng.standard_normal((6, 3, 4, 5)) + 1.0, device=device)
    ssr, alone = TorchSSR(window=3), TorchSSR(window=3)
    for t in range(3):
        ssr.step(x[t])
        alone.step(x[t, :2])
    before = (ssr.buffer.clone(), ssr.count.clone(), ssr.last_weights.clone(),
              ssr.n_degenerate.clone())
    m = torch.tensor([True, True, False], device=device)
    inp = x[3].clone()
    out = ssr.step(x[3], mask=m)
    assert torch.equal(x[3], inp)  # the input is not mutated
    assert torch.equal(out[2], x[3, 2])
    assert torch.equal(ssr.buffer[:, 2], before[0][:, 2])
    assert ssr.count[2] == before[1][2] and ssr.n_degenerate[2] == before[3][2]
    assert torch.equal(ssr.last_weights[2], before[2][2])
    torch.testing.assert_close(out[:2], alone.step(x[3, :2]), rtol=1e-14, atol=0)
    torch.testing.assert_close(ssr.last_weights[:2], alone.last_weights, rtol=1e-14, atol=0)


def test_float_mask_equals_bool_mask(device) -> None:
    # CUT3R passes m as a float (0. / 1.), possibly shaped [B, 1, 1].
    rng = np.random.default_rng(6)
    x = torch.as_tensor(rng.standard_normal((5, 3, 2, 4)) + 1.0, device=device)
    a, b = TorchSSR(window=2), TorchSSR(window=2)
    mb = torch.tensor([[1, 0, 1], [0, 1, 1], [1, 1, 0], [0, 0, 0], [1, 1, 1]], device=device)
    for t in range(5):
        ya = a.step(x[t], mask=mb[t].bool())
        yb = b.step(x[t], mask=mb[t].to(x.dtype).view(3, 1, 1))
        assert torch.equal(ya, yb)
    assert torch.equal(a.count, b.count) and a.count.tolist() == mb.sum(0).clamp(max=2).tolist()


def test_every_sample_masked_changes_nothing(device) -> None:
    x = torch.ones(2, 3, 4, device=device)
    ssr = TorchSSR(window=3)
    ssr.step(x)
    buf, cnt = ssr.buffer.clone(), ssr.count.clone()
    y = ssr.step(5 * x, mask=torch.zeros(2, dtype=torch.bool, device=device))
    assert torch.equal(y, 5 * x) and torch.equal(ssr.buffer, buf) and torch.equal(ssr.count, cnt)


@pytest.mark.parametrize("how", ["indices", "bool", "tensor"])
def test_reset_empties_only_the_chosen_windows(device, how) -> None:
    rng = np.random.default_rng(7)
    x = torch.as_tensor(rng.standard_normal((5, 3, 2, 4)) + 1.0, device=device)
    ssr = TorchSSR(window=4, affinity="softmax")
    for t in range(4):
        ssr.step(x[t])
    keep = ssr.step(x[4].clone())  # reference for samples 0 and 2
    ssr2 = TorchSSR(window=4, affinity="softmax")
    for t in range(4):
        ssr2.step(x[t])
    arg = {"indices": [1], "bool": torch.tensor([False, True, False], device=device),
           "tensor": torch.tensor([1], device=device)}[how]
    ssr2.reset(arg)
    assert ssr2.count.tolist() == [4, 0, 4] and ssr2.n_degenerate[1] == 0
    assert not ssr2.buffer[:, 1].any() and not ssr2.last_weights[1].any()
    y = ssr2.step(x[4])
    assert torch.equal(y[1], x[4, 1])  # a window of one: the state passes unchanged
    assert torch.equal(y[[0, 2]], keep[[0, 2]])


def test_reset_all_and_before_the_first_step(device) -> None:
    ssr = TorchSSR(window=2)
    ssr.reset()  # nothing stored: a no-op
    x = torch.arange(24.0, device=device).view(2, 3, 4) + 1
    ssr.step(x)
    ssr.step(2 * x)
    ssr.reset()
    assert ssr.count.tolist() == [0, 0]
    assert torch.equal(ssr.step(3 * x), 3 * x)


# --------------------------------------------------------------------------- dtypes, compile


@pytest.mark.parametrize(
    ("dtype", "acc"),
    [("float64", "float64"), ("float32", "float32"), ("bfloat16", "float32"),
     ("float16", "float32")],
)
def test_dtype_policy(device, dtype, acc) -> None:
    # The buffer and the output keep the input dtype; weights and squared norms
    # are accumulated in float32 (float64 for float64 input).
    dt, at = getattr(torch, dtype), getattr(torch, acc)
    ssr = TorchSSR(window=3, granularity="token")
    x = torch.ones(2, 3, 4, device=device, dtype=dt)
    y = ssr.step(x)
    y = ssr.step(x * 2)
    assert y.dtype == dt and ssr.buffer.dtype == dt
    assert ssr.last_weights.dtype == at and ssr.last_weights.shape == (2, 3, 3)
    torch.testing.assert_close(ssr.last_weights[..., -2:].sum(-1), torch.ones(2, 3, dtype=at,
                                                                          device=device))


class _SyncingOps:
    """Records the aten calls that make the host wait for the device (on CUDA).

    ``_local_scalar_dense`` is what ``.item()``, ``float(t)``, ``bool(t)`` and
    ``.tolist()`` call; ``nonzero``, ``masked_select`` and indexing with a
    boolean tensor produce data-dependent shapes. On the CPU nothing waits, but
    the same calls appear, so this runs wherever the tests run.
    """

    SYNCING = ("_local_scalar_dense", "nonzero", "masked_select", "unique", "_unique2")

    def __init__(self) -> None:
        from torch.utils._python_dispatch import TorchDispatchMode

        found: list[str] = []
        syncing = self.SYNCING

        class Mode(TorchDispatchMode):
            def __torch_dispatch__(self, func, types, args=(), kwargs=None):
                name = func.overloadpacket.__name__
                if name in syncing:
                    found.append(name)
                if name in ("index", "index_put", "index_put_"):
                    idx = args[1] if len(args) > 1 else []
                    if any(isinstance(i, torch.Tensor) and i.dtype == torch.bool for i in idx):
                        found.append(f"{name} with a bool index")
                return func(*args, **(kwargs or {}))

        self.found, self.mode = found, Mode()


def _syncing_calls(fn) -> list[str]:
    rec = _SyncingOps()
    with rec.mode:
        fn()
    return rec.found


@pytest.mark.filterwarnings("ignore:SSR. with exclude_self=True:UserWarning")
@pytest.mark.parametrize("granularity", ["state", "token"])
@pytest.mark.parametrize("kind", ["dot", "softmax", "cosine"])
def test_step_and_reset_never_wait_for_the_device(kind, granularity) -> None:
    # No host-device synchronisation inside a step or a reset (after the first,
    # allocating step): no scalar read-back, no data-dependent shape.
    ssr = TorchSSR(window=3, affinity=kind, granularity=granularity, exclude_self=True)
    x = torch.randn(2, 3, 4, generator=torch.Generator().manual_seed(0))
    ssr.step(x)
    m = torch.tensor([True, False])
    assert _syncing_calls(lambda: [ssr.step(x, m), ssr.step(x), ssr.reset(m),
                                   ssr.reset([1]), ssr.step(x, m.float())]) == []
    # The recorder can fail: .item() and boolean indexing are caught.
    assert _syncing_calls(lambda: x.sum().item()) == ["_local_scalar_dense"]
    assert _syncing_calls(lambda: x[x > 0])


def test_step_is_one_graph_without_data_dependent_control_flow() -> None:
    # Dynamo traces the whole step as one graph (fullgraph=True raises on a graph
    # break, which Python branching on a tensor value would cause).
    torch._dynamo.reset()
    for token in (False, True):
        ssr = TorchSSR(window=3, affinity="softmax", granularity="token" if token else "state")
        x = torch.randn(2, 3, 4, generator=torch.Generator().manual_seed(0))
        ssr.step(x)
        fn = torch.compile(ssr_step, backend="eager", fullgraph=True)
        for mask in (None, torch.tensor([True, False])):
            out = fn(ssr._buffer, ssr._sqnorm, ssr._count, ssr._pos, ssr._ndeg, ssr._weights,
                     x, mask, kind="softmax", token=token, corrected=True, temperature=None,
                     exclude_self=True)
            assert out.shape == x.shape

    # The check can fail: a branch on a tensor value breaks the graph.
    def branchy(x):
        return x if x.sum() > 0 else -x

    with pytest.raises(Exception, match=r"(?i)data-dependent"):
        torch.compile(branchy, backend="eager", fullgraph=True)(torch.ones(2))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA (sync debug mode)")
def test_no_synchronisation_on_cuda() -> None:
    ssr = TorchSSR(window=4, affinity="cosine")
    x = torch.randn(2, 8, 16, device="cuda")
    m = torch.tensor([True, False], device="cuda")
    r = torch.tensor([True, False], device="cuda")  # made before: a host-to-device copy
    ssr.step(x, m)  # allocation may synchronise; the steps after it must not
    torch.cuda.set_sync_debug_mode("error")
    try:
        for _ in range(3):
            x = ssr.step(x, m)
        ssr.reset(r)
        x = ssr.step(x, m.float())
    finally:
        torch.cuda.set_sync_debug_mode("default")


def _state_tensors(ssr: TorchSSR) -> list:
    return [ssr._buffer, ssr._sqnorm, ssr._count, ssr._pos, ssr._ndeg, ssr._weights]


def test_state_is_updated_in_place(device) -> None:
    # Steps and resets write into the same storage (what a CUDA graph of the
    # step needs: a replay reads and writes the addresses it captured).
    ssr = TorchSSR(window=3, affinity="cosine", granularity="token")
    x = torch.randn(2, 3, 4, generator=torch.Generator().manual_seed(1)).to(device)
    ssr.step(x)
    ptrs = [t.data_ptr() for t in _state_tensors(ssr)]
    count = ssr.count
    for mask in (None, torch.tensor([True, False], device=device)):
        ssr.step(x, mask)
        ssr.reset([0])
        ssr.step(2 * x, mask)
    assert [t.data_ptr() for t in _state_tensors(ssr)] == ptrs
    assert count is ssr.count and count.tolist() == [1, 3]  # a live view of the state


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA (CUDA graphs)")
def test_cuda_graph_replay_equals_eager() -> None:
    # The step captured once in a CUDA graph and replayed gives the eager
    # results: the launch overhead of some 50 small kernels goes away.
    gen = torch.Generator(device="cuda").manual_seed(0)
    xs = torch.randn(12, 2, 16, 32, device="cuda", generator=gen) + 1.0
    ms = torch.rand(12, 2, device="cuda", generator=gen) > 0.3
    eager, graphed = TorchSSR(window=4), TorchSSR(window=4)
    static_x, static_m = xs[0].clone(), ms[0].clone()
    eager.step(xs[0], ms[0])
    graphed.step(static_x, static_m)  # allocates; warm-up on a side stream below
    s = torch.cuda.Stream()
    s.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(s):
        probe = TorchSSR(window=4)
        probe.step(static_x, static_m)
        probe.step(static_x, static_m)
    torch.cuda.current_stream().wait_stream(s)
    g = torch.cuda.CUDAGraph()
    with torch.cuda.graph(g):
        static_out = graphed.step(static_x, static_m)
    for t in range(1, 12):
        ye = eager.step(xs[t], ms[t])
        static_x.copy_(xs[t])  # capturing did not run the step: replay t is step t
        static_m.copy_(ms[t])
        g.replay()
        torch.testing.assert_close(static_out, ye, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(graphed.last_weights, eager.last_weights, rtol=1e-5, atol=1e-6)
    assert torch.equal(graphed.count, eager.count)


def test_compiled_step_gives_the_same_result(device) -> None:
    # torch.compile (inductor) of the step passes the oracle, within the dtype tolerance
    # (fused reductions round differently) and with the degenerate counts exact, on the
    # masked, reset and degenerate cases. (It is so compared with eager too: both pass the
    # same oracle at the same tolerance. Each compiled instance costs a compilation, about
    # 15 s on a 2-core machine, so the cases are these four.)
    names = {"mask-softmax-token-float32", "reset-dot-state-float64",
             "degenerate-negative-sum-state-corrected-float32", "grid-cosine-state-raw-bfloat16"}
    cases = [c for c in oracle.canonical_cases() if c.name in names]
    assert len(cases) == len(names)
    to_backend, to_numpy = oracle_adapters(device)
    torch._dynamo.reset()  # a clean recompile budget, whatever ran before
    try:
        probe = TorchSSR(window=2, compile=True)
        probe.step(torch.ones(1, 2, 3, device=device))
    except Exception as exc:  # inductor needs a working C++ compiler (or triton on CUDA)
        pytest.skip(reason=f"torch.compile (inductor) unavailable here: {exc!r:.200}")
    built = []

    def compiled(**kw):
        built.append(TorchSSR(**kw, compile=True))
        return built[-1]

    report = oracle.check(compiled, cases, to_backend=to_backend, to_numpy=to_numpy)
    assert report.passed, report
    assert len(built) == len(cases) and all(b.n_degenerate is not None for b in built)
    assert int(sum(b.n_degenerate.sum() for b in built)) > 0  # the degenerate case was one


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        ({"window": 0}, ValueError, r"window: expected an int >= 1, got 0"),
        ({"window": 2.0}, TypeError, r"window: expected an int >= 1, got 2.0"),
        ({"affinity": "lsr"}, ValueError, r"affinity: expected one of .*got 'lsr'"),
        ({"granularity": "pixel"}, ValueError,
         r"granularity: expected one of 'state', 'token', got 'pixel'"),
        ({"feed": "both"}, ValueError,
         r"feed: expected one of 'corrected', 'raw', got 'both'"),
        ({"combine": "projector"}, ValueError,
         r"combine: expected one of 'linear', got 'projector'"),
        ({"temperature": 0.0}, ValueError,
         r"temperature: expected a finite number > 0 or None, got 0.0"),
        ({"temperature": np.inf}, ValueError,
         r"temperature: expected a finite number > 0 or None, got inf"),
        ({"temperature": "abc"}, TypeError,
         r"temperature: expected a finite number > 0 or None, got str"),
        ({"exclude_self": "False"}, TypeError, r"exclude_self: expected a bool, got str"),
    ],
)
def test_bad_options_are_rejected(kwargs, exc, match) -> None:
    with pytest.raises(exc, match=match):
        TorchSSR(**kwargs)


def test_options_follow_the_window_keyword_only_in_the_oracle_order() -> None:
    import inspect

    with pytest.raises(TypeError, match="positional"):
        TorchSSR(8, "dot")  # type: ignore[misc]
    ours = inspect.signature(TorchSSR).parameters
    oracle_params = inspect.signature(selfexpr.SSR).parameters
    shared = [p for p in oracle_params if p in ours]
    assert shared == [p for p in ours if p in oracle_params]  # the same order
    assert shared == ["window", "affinity", "combine", "feed", "temperature", "exclude_self",
                      "granularity"]
    for name in shared[1:]:
        assert ours[name].kind is inspect.Parameter.KEYWORD_ONLY
        assert oracle_params[name].kind is inspect.Parameter.KEYWORD_ONLY
        assert ours[name].default == oracle_params[name].default


def test_bad_steps_are_rejected(device) -> None:
    ssr = TorchSSR(window=2)
    with pytest.raises(TypeError, match=r"state: expected a floating torch.Tensor, got ndarray"):
        ssr.step(np.ones((1, 2, 3)))
    with pytest.raises(TypeError, match=r"expected a floating torch.Tensor, got torch.int64"):
        ssr.step(torch.ones(1, 2, 3, dtype=torch.int64))
    with pytest.raises(ValueError, match=r"state: expected shape \(B, N, D\), got \(2, 3\)"):
        ssr.step(torch.ones(2, 3))
    x = torch.ones(2, 3, 4, device=device)
    ssr.step(x)
    with pytest.raises(ValueError, match=r"state: expected shape, dtype and device \(2, 3, 4\)"):
        ssr.step(torch.ones(2, 3, 5, device=device))
    with pytest.raises(ValueError, match=r"got \(2, 3, 4\), torch.float64"):
        ssr.step(x.double())
    with pytest.raises(ValueError, match=r"mask: expected 2 elements \(one per sample\)"):
        ssr.step(x, mask=torch.ones(3, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"indices: expected a bool mask of shape \(2,\)"):
        ssr.reset(torch.ones(3, dtype=torch.bool))
    with pytest.raises(RuntimeError, match=r"_count: not available before the first step"):
        _ = TorchSSR().count
    assert ssr.count.tolist() == [1, 1]  # the rejected steps left no trace


# --------------------------------------------------------------------------- docs


def test_docs_cut3r_snippet_runs() -> None:
    # The annotated CUT3R loop of docs/backends.md runs as written.
    text = (ROOT / "docs" / "backends.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    loop = [b for b in blocks if "state = new * m + state * (1 - m)" in b]
    assert loop, "docs/backends.md: the CUT3R loop snippet is missing"
    namespace: dict = {}
    exec(compile(loop[0], "docs/backends.md", "exec"), namespace)
    assert namespace["state"].shape == namespace["new"].shape


# --------------------------------------------------------------------------- review fixes


@pytest.mark.parametrize(
    "kwargs",
    [
        {"temperature": np.inf}, {"temperature": -np.inf}, {"temperature": np.nan},
        {"temperature": "abc"}, {"temperature": 0}, {"temperature": -1.0},
        {"temperature": [1.0]}, {"window": 0}, {"window": -3}, {"window": 2.5},
        {"window": True}, {"window": np.bool_(True)}, {"window": "4"},
        {"exclude_self": "False"}, {"exclude_self": 0}, {"exclude_self": None},
        {"feed": "both"}, {"granularity": "pixel"},
    ],
)
def test_options_are_rejected_exactly_as_by_the_oracle(kwargs) -> None:
    # Same exception type and message as selfexpr.SSR: one validator for both.
    with pytest.raises((TypeError, ValueError)) as ref:
        selfexpr.SSR(**kwargs)
    with pytest.raises(ref.type) as got:
        TorchSSR(**kwargs)
    assert str(got.value) == str(ref.value)


@pytest.mark.parametrize(
    "kwargs",
    [{"window": np.int64(4)}, {"window": np.int32(1)}, {"exclude_self": np.bool_(True)},
     {"temperature": np.float32(2.5)}, {"temperature": 3}],
)
def test_options_accepted_by_the_oracle_are_accepted(device, kwargs) -> None:
    ssr = TorchSSR(affinity="softmax", feed="raw", **kwargs)
    ref = selfexpr.SSR(affinity="softmax", feed="raw", **kwargs)
    assert type(ssr.window) is int and ssr.window == ref.window
    assert ssr.exclude_self == ref.exclude_self and ssr.temperature == ref.temperature
    # ... and they run: a window of np.int64(4) holds 4 states.
    x = torch.ones(2, 3, 4, dtype=torch.float64, device=device)
    for t in range(6):
        ssr.step((t + 1) * x)
    assert ssr.last_weights.shape[-1] == ref.window


@pytest.mark.parametrize("bad", [[5], [2], [-1], [0, 7], np.array([3]), (2,)])
def test_reset_rejects_out_of_range_indices_on_the_host(device, bad) -> None:
    ssr = TorchSSR(window=3)
    x = torch.ones(2, 3, 4, device=device)
    ssr.step(x)
    ssr.step(2 * x)
    with pytest.raises(ValueError, match=r"indices: expected sample indices in \[0, 2\), got"):
        ssr.reset(bad)
    assert ssr.count.tolist() == [2, 2]  # nothing was reset


def test_reset_accepts_host_sequences_and_rejects_float_indices(device) -> None:
    ssr = TorchSSR(window=3)
    x = torch.ones(3, 2, 2, device=device)
    ssr.step(x)
    ssr.reset([])  # nothing chosen: a no-op
    assert ssr.count.tolist() == [1, 1, 1]
    ssr.reset(np.array([False, True, False]))  # a host bool mask
    assert ssr.count.tolist() == [1, 0, 1]
    ssr.reset(np.array([2], dtype=np.uint8))
    assert ssr.count.tolist() == [1, 0, 0]
    with pytest.raises(TypeError,
                       match=r"indices: expected ints or a bool mask, got dtype float64"):
        ssr.reset([0.0])
    assert ssr.count.tolist() == [1, 0, 0]


def test_oracle_adapter_copies_its_input() -> None:
    # torch.as_tensor would share a float64 CPU array's memory: the adapter must not.
    to_backend, _ = oracle_adapters("cpu")
    for dtype in ("float64", "float32", "float16", "bfloat16"):
        a = np.array([1.0, 2.0])
        t = to_backend(a, dtype)
        t.add_(1)
        assert a.tolist() == [1.0, 2.0], dtype
    m = np.array([True, False])
    to_backend(m, "bool").logical_not_()
    assert m.tolist() == [True, False]


class _Overwriting(TorchSSR):
    """A faulty port: writes its output into its input (an in-place update)."""

    def step(self, state, mask=None):
        y = super().step(state, mask)
        state.copy_(y)
        return y


def test_a_backend_that_mutates_its_input_fails_check(device) -> None:
    cases = [c for c in oracle.canonical_cases()
             if c.name in ("grid-dot-state-corrected-float64", "grid-dot-state-raw-float32")]
    before = [c.states.copy() for c in cases]
    to_backend, to_numpy = oracle_adapters(device)
    with pytest.raises(AssertionError, match=(
            r"2 of 2 .*grid-dot-state-corrected-float64 \(mutated its input\), "
            r"grid-dot-state-raw-float32 \(mutated its input\)")) as info:
        oracle.check(_Overwriting, cases, to_backend=to_backend, to_numpy=to_numpy)
    assert "MUTATED" in str(info.value)
    report = oracle.check(_Overwriting, cases, to_backend=to_backend, to_numpy=to_numpy,
                          raise_on_failure=False)
    for r in report.results:
        # The outputs themselves are right: only the mutation fails the case.
        assert r.mutated and not r.passed and r.state_error <= r.tolerance, r.name
    for c, b in zip(cases, before, strict=True):
        assert np.array_equal(c.states, b), c.name  # the cases' data survived
    # The honest backend on the same cases: not mutated, passes.
    ok = oracle.check(TorchSSR, cases, to_backend=to_backend, to_numpy=to_numpy)
    assert not any(r.mutated for r in ok.results)


def test_float16_cases_exist_and_need_their_tolerance(device) -> None:
    # float16 (u = 2^-11) rounds for real (beyond the float32 bound) and stays within
    # 8u = 2^-8, its tolerance (docs/backends.md, Proposition BK5).
    u = 2.0**-11
    cases = [c for c in oracle.canonical_cases() if c.dtype == "float16"]
    assert len(cases) >= 10
    assert any(c.ssr_kwargs["feed"] == "corrected" and c.states.shape[0] >= 200 for c in cases)
    report = _check(cases, device)
    worst = report.worst()["float16"]
    assert oracle.TOLERANCES["float32"] < worst <= 8 * u == oracle.TOLERANCES["float16"]
    assert max(r.state_error for r in report.results) >= u / 4


def test_frozen_output_configuration_warns_like_the_oracle() -> None:
    with pytest.warns(UserWarning, match=r"exclude_self=True and feed='corrected'"):
        TorchSSR(window=3, exclude_self=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        TorchSSR(window=3, exclude_self=True, feed="raw")  # the meaningful one: silent

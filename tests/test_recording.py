"""Recording state streams (grassmann_ssr.recording): the growing .npy, a writer killed
mid-run, and the PyTorch forward hook."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from grassmann_ssr import cli, recording, streams
from grassmann_ssr.recording import StateWriter


def data_offset(path) -> int:
    with open(path, "rb") as f:
        version = np.lib.format.read_magic(f)
        assert version == (1, 0)
        np.lib.format.read_array_header_1_0(f)
        return f.tell()


def test_round_trip_and_a_header_of_fixed_length(tmp_path):
    path = tmp_path / "s.npy"
    rng = np.random.default_rng(0)
    frames = rng.normal(size=(12, 4, 3)).astype(np.float32)
    offsets = []
    with StateWriter(path) as w:
        for t, x in enumerate(frames):
            w.append(x)
            offsets.append(data_offset(path))
            # After every frame the file is a whole .npy holding the frames so far.
            np.testing.assert_array_equal(np.load(path), frames[: t + 1])
    assert len(set(offsets)) == 1 and offsets[0] % 64 == 0
    with streams.open_stream(path) as s:
        assert (s.frames, s.state_shape, s.dtype) == (12, (4, 3), np.float32)
        np.testing.assert_array_equal(s.read(0, 12), frames)


def test_dtype_casts_and_refusals(tmp_path):
    path = tmp_path / "s.npy"
    with StateWriter(path, dtype=np.float32) as w:
        w.append(np.ones((2, 2)))            # float64 stored as float32
        with pytest.raises(ValueError, match=r"expected shape \(2, 2\).*at frame 1"):
            w.append(np.ones((2, 3)))
        with pytest.raises(ValueError, match="NaN or Inf at frame 1"):
            w.append(np.full((2, 2), np.inf))
        with pytest.raises(TypeError, match="real numbers"):
            w.append(np.array([["a", "b"], ["c", "d"]]))
        assert w.frames == 1
    assert np.load(path).dtype == np.float32 and np.load(path).shape == (1, 2, 2)
    with pytest.raises(FileExistsError, match="overwrite=True"):
        StateWriter(path)
    with StateWriter(path, overwrite=True) as w:
        w.append(np.zeros(3, dtype=np.int16))
        with pytest.raises(TypeError, match="cannot store dtype float64 as int16"):
            w.append(np.zeros(3))
    with pytest.raises(ValueError, match="closed"):
        w.append(np.zeros(3, dtype=np.int16))
    w.close()  # closing again does nothing
    with pytest.raises(ValueError, match=r"expected a \.npy file"):
        StateWriter(tmp_path / "s.bin")
    with StateWriter(tmp_path / "empty.npy"):
        pass
    assert np.load(tmp_path / "empty.npy").shape == (0,)


WRITER = textwrap.dedent("""
    import sys
    import numpy as np
    from grassmann_ssr.recording import StateWriter
    with StateWriter(sys.argv[1], header_every=int(sys.argv[2])) as w:
        t = 0
        while True:
            w.append(np.full((64, 64), t, dtype=np.float32))
            t += 1
            print(t, flush=True)
""")


@pytest.mark.parametrize("every", [1, 5])
def test_a_killed_writer_leaves_a_readable_prefix(tmp_path, every):
    path = tmp_path / "s.npy"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path), str(every)],
                            stdout=subprocess.PIPE, text=True)
    try:
        for line in proc.stdout:
            if int(line) >= 40:
                break
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    X = np.load(path)
    # At least the frames whose header update was reported; a multiple of header_every.
    assert X.shape[0] >= 40 - (every - 1) and X.shape[0] % every == 0
    assert X.shape[1:] == (64, 64)
    np.testing.assert_array_equal(X[:, 0, 0], np.arange(X.shape[0], dtype=np.float32))
    np.testing.assert_array_equal(X, np.broadcast_to(X[:, :1, :1], X.shape))
    with streams.open_stream(path) as s:
        assert s.frames == X.shape[0]


def test_record_module_on_a_gru_cell(tmp_path):
    torch = pytest.importorskip("torch")
    torch.manual_seed(0)
    cell = torch.nn.GRUCell(3, 5)
    path = tmp_path / "h.npy"
    h = torch.zeros(2, 5)
    expected = []
    t_axis = torch.linspace(0, 6, 120)
    with recording.record_module(cell, path, lambda out: out[1], every=2), torch.no_grad():
        for t in range(120):
            x = torch.stack([torch.sin(t_axis[t] + k) for k in range(3)])[None].repeat(2, 1)
            h = cell(x + 0.1 * torch.randn(2, 3), h)
            if t % 2 == 0:
                expected.append(h[1].numpy().copy())
    cell(torch.zeros(2, 3), h)  # after the recorder closed: the hook is gone
    X = np.load(path)
    assert X.shape == (60, 5)
    np.testing.assert_array_equal(X, np.array(expected))
    out, err = _Capture(), _Capture()
    assert cli.main(["diagnose", str(path), "--n-boot", "20", "--quiet"], out=out,
                    err=err) == 0
    assert err.text == ""
    with pytest.raises(TypeError, match=r"torch\.nn\.Module"):
        recording.record_module(object(), tmp_path / "x.npy")


class _Capture:
    def __init__(self):
        self.text = ""

    def write(self, s):
        self.text += s

    def flush(self):
        pass

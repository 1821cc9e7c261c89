"""Recording a model's state stream to disk, one frame at a time, in bounded memory.

:class:`StateWriter` appends one state per frame to a stacked ``.npy`` file
whose length grows; its header is rewritten in place after every frame (or
every ``header_every`` frames), after the frame's bytes, so that a process
killed at any moment leaves a file that ``numpy.load`` and
:func:`grassmann_ssr.streams.open_stream` read: the frames its header counts,
a prefix of what was appended. :func:`record_module` attaches a writer to a
PyTorch module with a forward hook.

Public API
----------
StateWriter
    Open a path, :meth:`~StateWriter.append` states, :meth:`~StateWriter.close`.
record_module, ModuleRecorder
    Record what a function selects from a module's output on every forward call.

Examples
--------
>>> import tempfile, pathlib
>>> path = pathlib.Path(tempfile.mkdtemp()) / "states.npy"
>>> with StateWriter(path) as w:
...     for t in range(5):
...         w.append(np.full((3, 2), t, dtype=np.float32))
>>> np.load(path).shape
(5, 3, 2)
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ._validation import check_bool, check_int

__all__ = ["ModuleRecorder", "StateWriter", "record_module"]

_MAGIC = b"\x93NUMPY\x01\x00"  # format version 1.0: a 2-byte header length
# The frame count is written with room for this many digits, so the header keeps its
# length as the stream grows and can be rewritten in place (numpy itself pads its
# headers the same way for the same reason, GROWTH_AXIS_MAX_DIGITS).
_COUNT_DIGITS = 21


def _header(descr: str, shape: tuple[int, ...]) -> bytes:
    """A ``.npy`` version 1.0 header for ``shape``, padded to a fixed length.

    The length depends on ``descr`` and the state's shape only, not on the
    frame count, and is a multiple of 64 (the alignment numpy writes).
    """
    text = f"{{'descr': {descr!r}, 'fortran_order': False, 'shape': {shape!r}, }}"
    count_len = len(str(shape[0]))
    fixed = len(text) - count_len + _COUNT_DIGITS
    total = -(-(len(_MAGIC) + 2 + fixed + 1) // 64) * 64
    body = text.ljust(total - len(_MAGIC) - 2 - 1) + "\n"
    return _MAGIC + len(body).to_bytes(2, "little") + body.encode("latin1")


class StateWriter:
    """Append states, one per frame, to a stacked ``.npy`` of growing length.

    Parameters
    ----------
    path : str or path-like
        The ``.npy`` file to write. An existing file is refused unless
        ``overwrite``.
    dtype : numpy dtype, optional
        The stored dtype; default the first state's (float32 for a
        bfloat16 or float16 tensor). Later states are cast to it (a cast
        that is not "same_kind", e.g. float to int, is refused).
    overwrite : bool, optional
        Replace an existing file (default False).
    header_every : int, optional
        Rewrite the header after every this many frames (default 1: a killed
        writer loses at most the frame it was writing).
    sync : bool, optional
        ``os.fsync`` at each header update, so the prefix survives a power
        loss too, not just a killed process (slower; default False).

    Attributes
    ----------
    frames : int
        States appended so far.
    state_shape : tuple of int or None
        The shape of one state (None before the first).

    Raises
    ------
    FileExistsError
        ``path`` exists and ``overwrite`` is False.
    ValueError
        A state of another shape than the first, an empty state, a state with
        NaN or Inf (refused: the diagnostic would refuse the file), or a
        ``path`` without the ``.npy`` suffix.
    TypeError
        A non-numeric state, or one that cannot be cast to ``dtype``.

    Notes
    -----
    Memory is one state: each is written as it comes. The file is valid
    after every header update: a ``.npy`` version 1.0 header whose frame
    count has room for 21 digits, then ``frames`` states in C order. Bytes of
    a frame being written when the process died lie after the counted ones
    and are ignored by every reader.
    """

    def __init__(self, path: str | os.PathLike, *, dtype: Any = None, overwrite: bool = False,
                 header_every: int = 1, sync: bool = False):
        self.path = Path(path)
        if self.path.suffix != ".npy":
            raise ValueError(f"path: expected a .npy file, got {str(self.path)!r}")
        overwrite = check_bool(overwrite, "overwrite")
        self._every = check_int(header_every, "header_every", 1)
        self._sync = check_bool(sync, "sync")
        self._dtype = None if dtype is None else np.dtype(dtype)
        if self._dtype is not None and self._dtype.kind not in "fiu":
            raise TypeError(f"dtype: expected a real numeric dtype, got {self._dtype}")
        mode = "wb" if overwrite else "xb"
        try:
            self._file = open(self.path, mode, buffering=0)  # closed in close()
        except FileExistsError:
            raise FileExistsError(f"path: {self.path} exists; pass overwrite=True to replace "
                                  f"it") from None
        self.frames = 0
        self.state_shape: tuple[int, ...] | None = None
        self._written_count = -1

    def append(self, state: Any) -> None:
        """Write one state (an array, or anything ``numpy.asarray`` takes: a CPU tensor)."""
        if self._file is None:
            raise ValueError(f"{self.path}: the writer is closed")
        x = _as_numpy(state)
        if x.dtype.kind not in "fiu":
            raise TypeError(f"state: expected real numbers, got dtype {x.dtype}")
        if self.state_shape is None:
            if x.ndim == 0 or x.size == 0:
                raise ValueError(f"state: expected a non-empty array, got shape {x.shape}")
            if self._dtype is None:
                self._dtype = x.dtype if x.dtype.itemsize >= 4 or x.dtype.kind != "f" \
                    else np.dtype(np.float32)
            self.state_shape = tuple(x.shape)
            # The first header moves the file position; later ones are rewritten in place.
            self._file.write(_header(self._dtype.str, (0, *self.state_shape)))
            self._written_count = 0
        elif x.shape != self.state_shape:
            raise ValueError(f"state: expected shape {self.state_shape} (frame 0's), got "
                             f"{x.shape} at frame {self.frames}")
        if x.dtype.kind == "f" and not np.all(np.isfinite(x)):
            raise ValueError(f"state: expected finite values, got NaN or Inf at frame "
                             f"{self.frames}")
        if not np.can_cast(x.dtype, self._dtype, casting="same_kind"):
            raise TypeError(f"state: cannot store dtype {x.dtype} as {self._dtype}")
        data = np.ascontiguousarray(x, dtype=self._dtype)
        self._file.write(memoryview(data.reshape(-1).view(np.uint8)))
        self.frames += 1
        if self.frames % self._every == 0:
            self._write_header()

    def _write_header(self) -> None:
        # After the frame's bytes: the header never counts a frame not yet on disk.
        header = _header(self._dtype.str, (self.frames, *self.state_shape))
        os.pwrite(self._file.fileno(), header, 0)
        if self._sync:
            os.fsync(self._file.fileno())
        self._written_count = self.frames

    def close(self) -> None:
        """Write the final header and close the file (again: nothing)."""
        if self._file is None:
            return
        try:
            if self.state_shape is not None and self._written_count != self.frames:
                self._write_header()
            elif self.state_shape is None:
                # No state came: an empty stream of unknown shape, still a valid .npy.
                self._file.write(_header("<f4", (0,)))
            if self._sync:
                os.fsync(self._file.fileno())
        finally:
            self._file.close()
            self._file = None

    def __enter__(self) -> StateWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        if getattr(self, "_file", None) is not None:
            self.close()


def _as_numpy(state: Any) -> np.ndarray:
    """A CPU NumPy copy-free view where possible; a torch tensor is detached and moved."""
    if hasattr(state, "detach") and hasattr(state, "cpu"):  # a torch tensor, duck-typed
        state = state.detach()
        if str(state.dtype) in ("torch.bfloat16", "torch.float16"):
            state = state.float()  # numpy has no bfloat16
        return state.cpu().numpy()
    return np.asarray(state)


class ModuleRecorder:
    """A forward hook that writes the selected state of every call; made by :func:`record_module`.

    Attributes
    ----------
    writer : StateWriter
    """

    def __init__(self, module: Any, writer: StateWriter, select: Callable[..., Any],
                 every: int):
        self.writer, self._select, self._every = writer, select, every
        self._calls = 0
        self._handle = module.register_forward_hook(self._hook)

    def _hook(self, module: Any, inputs: Any, output: Any) -> None:
        self._calls += 1
        if (self._calls - 1) % self._every == 0:
            self.writer.append(self._select(output))

    def close(self) -> None:
        """Remove the hook and close the file."""
        if self._handle is not None:
            self._handle.remove()
            self._handle = None
        self.writer.close()

    def __enter__(self) -> ModuleRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def record_module(module: Any, path: str | os.PathLike,
                  select: Callable[[Any], Any] = lambda output: output, *, every: int = 1,
                  **writer_options: Any) -> ModuleRecorder:
    """Record ``select(output)`` of every forward call of a PyTorch module to ``path``.

    Parameters
    ----------
    module : torch.nn.Module
        The module whose output holds the state (for CUT3R, the block that
        returns the updated state tokens).
    path : str or path-like
        The ``.npy`` file (:class:`StateWriter`).
    select : callable, optional
        Maps the module's output to one frame's state, e.g.
        ``lambda out: out[0]`` for the first sample of a batch, or
        ``lambda out: out[1]`` for the second element of a tuple. Default:
        the output itself.
    every : int, optional
        Record every ``every``-th call (default 1: all).
    **writer_options
        ``dtype``, ``overwrite``, ``header_every``, ``sync`` of :class:`StateWriter`.

    Returns
    -------
    ModuleRecorder
        A context manager; leaving it (or ``close()``) removes the hook and
        closes the file.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> torch = __import__("pytest").importorskip("torch")
    >>> cell = torch.nn.GRUCell(4, 6)
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "h.npy"
    >>> h = torch.zeros(1, 6)
    >>> with record_module(cell, path, lambda out: out[0]), torch.no_grad():
    ...     for t in range(10):
    ...         h = cell(torch.ones(1, 4), h)
    >>> np.load(path).shape
    (10, 6)
    """
    if not hasattr(module, "register_forward_hook"):
        raise TypeError(f"module: expected a torch.nn.Module, got {type(module).__name__}")
    if not callable(select):
        raise TypeError(f"select: expected a function of the module's output, got "
                        f"{type(select).__name__}")
    every = check_int(every, "every", 1)
    return ModuleRecorder(module, StateWriter(path, **writer_options), select, every)


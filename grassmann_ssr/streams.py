"""Recorded state streams on disk, read frame block by frame block, and their variogram.

A *stream* is a model's state, one array per frame, oldest first, as a user
records it: a stacked ``.npy`` (what :mod:`grassmann_ssr.recording` writes), a
member of an ``.npz``, a folder of per-frame ``.npy`` files, a PyTorch
``.pt``/``.pth`` file (a tensor or a list of tensors), a ``.safetensors``
file, or an HDF5 dataset. :func:`open_stream` reads only its header;
:func:`lagged_sq_distances` then computes the table the stream diagnostic
fits, ``D[l - 1, t] = d(S_t, S_(t+l))^2``, in one pass over the frames, with
a few blocks of frames in memory at a time, whatever the stream's length.

Public API
----------
open_stream, Stream, StreamError, FORMATS
    A stream on disk: its shape, dtype, frames in blocks, the file's digest;
    one-line errors that name the file (and the frame).
lagged_sq_distances, LaggedDistances, SPANS
    The lagged squared distances of a stream, under the flattened Frobenius
    distance or the projection distance of the stream's bases (or of the
    span of each state's rows or columns).
diagnose_stream
    :func:`grassmann_ssr.theory.diagnose` for a stream on disk.

Notes
-----
Bounded memory: a ``.npy`` is read with file offsets (``os.pread``), never
memory-mapped, because the pages of a map count in the process's resident
memory once touched; the other formats are read a block of frames at a time
through their own libraries. The distance pass holds the last ``max_lag``
frames and one new block, converted to float64.
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import re
import warnings
import zipfile
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import theory
from ._validation import as_generator, check_int, choice
from .manifold import check_basis, dist_proj

__all__ = [
    "FORMATS",
    "SPANS",
    "LaggedDistances",
    "Stream",
    "StreamError",
    "diagnose_stream",
    "file_sha256",
    "lagged_sq_distances",
    "natural_key",
    "open_stream",
]

Array = np.ndarray

#: The formats :func:`open_stream` reads, by the name it reports.
FORMATS = ("npy", "npz", "folder", "torch", "safetensors", "hdf5")
#: What a token state's subspace is, with ``span``: the span of its rows or of its columns.
SPANS = ("rows", "columns")

_SUFFIXES = {".npy": "npy", ".npz": "npz", ".pt": "torch", ".pth": "torch",
             ".safetensors": "safetensors", ".h5": "hdf5", ".hdf5": "hdf5", ".hdf": "hdf5"}
_U = np.finfo(np.float64).eps / 2  # the unit roundoff of float64


class StreamError(ValueError):
    """A stream that cannot be read as a sequence of states; the message is one line
    that names the file (and the frame, where one frame is at fault)."""


# --------------------------------------------------------------------------- streams


@dataclass
class Stream:
    """A stream of states on disk, read a block of frames at a time.

    Made by :func:`open_stream`; use it as a context manager (or call
    :meth:`close`).

    Attributes
    ----------
    path : pathlib.Path
        The file or folder.
    format : str
        One of :data:`FORMATS`.
    key : str or None
        The member, tensor or dataset read (``.npz``, ``.safetensors``,
        HDF5, a ``.pt`` dict), else None.
    frames : int
        Number of frames ``T``.
    state_shape : tuple of int
        Shape of one state.
    dtype : numpy.dtype
        The stored dtype (blocks are returned in it).
    """

    path: Path
    format: str
    key: str | None
    frames: int
    state_shape: tuple[int, ...]
    dtype: np.dtype
    _read: Callable[[int, int], Array] = field(repr=False)
    _close: Callable[[], None] = field(repr=False, default=lambda: None)
    _names: list[str] | None = field(repr=False, default=None)
    _digest: Callable[[], str] | None = field(repr=False, default=None)

    def read(self, start: int, stop: int) -> Array:
        """Frames ``start`` to ``stop - 1`` as a new array, ``(stop - start, *state_shape)``.

        Raises
        ------
        StreamError
            The file cannot be read there (truncated, changed since it was opened).
        """
        try:
            block = self._read(start, stop)
        except StreamError:
            raise
        except Exception as exc:  # a library's own error: one line naming the file
            raise StreamError(f"{self.path}: cannot read frames {start} to {stop - 1} "
                              f"({_one_line(exc)})") from None
        return block

    def blocks(self, size: int) -> Iterator[tuple[int, Array]]:
        """``(start, frames)`` for consecutive blocks of at most ``size`` frames."""
        for start in range(0, self.frames, size):
            yield start, self.read(start, min(start + size, self.frames))

    def frame_name(self, t: int) -> str:
        """``"frame 12"``, with the frame's file name for a folder."""
        if self._names is not None:
            return f"frame {t} ({self._names[t]})"
        return f"frame {t}"

    def sha256(self) -> str:
        """The SHA-256 digest of the file (a folder: of its frame files' names and digests)."""
        if self._digest is not None:
            return self._digest()
        return file_sha256(self.path)

    def close(self) -> None:
        self._close()

    def __enter__(self) -> Stream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def file_sha256(path: Path) -> str:
    """The SHA-256 digest of one file, read in 8 MiB pieces."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while piece := f.read(8 << 20):
            h.update(piece)
    return h.hexdigest()


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 160 else text[:157] + "..."


def natural_key(name: str) -> list:
    """Sort key that orders ``frame2`` before ``frame10`` (digit runs compare as numbers).

    Examples
    --------
    >>> sorted(["f10.npy", "f2.npy", "f1.npy"], key=natural_key)
    ['f1.npy', 'f2.npy', 'f10.npy']
    """
    return [(0, int(p), p) if p.isdigit() else (1, 0, p) for p in re.split(r"(\d+)", name)]


def open_stream(path: str | os.PathLike, key: str | None = None, *,
                hash_reads: bool = False) -> Stream:
    """Open a recorded state stream, reading only its header (or the frames' headers).

    Parameters
    ----------
    path : str or path-like
        A stacked ``.npy`` of shape ``(T, *state_shape)``; an ``.npz`` (with
        ``key``, the member, unless it holds one array); a folder of per-frame
        ``.npy`` files, read in natural sort order (``2.npy`` before
        ``10.npy``); a ``.pt``/``.pth`` file holding a tensor (T, ...), a list
        or tuple of per-frame tensors, or a dict of them (with ``key``), read
        with ``torch.load(weights_only=True)``; a ``.safetensors`` file (with
        ``key`` unless it holds one tensor); an HDF5 file ``.h5``/``.hdf5``
        (with ``key``, the dataset's path, unless it holds one dataset).
    key : str, optional
        The member, tensor or dataset to read.
    hash_reads : bool, optional
        For a ``.npy``: hash the bytes as the frames are read in order, so
        that :meth:`Stream.sha256` after one pass costs no second read of the
        file (default False: :meth:`Stream.sha256` reads the file).

    Returns
    -------
    Stream

    Raises
    ------
    StreamError
        A missing or unreadable file, an unknown format, a missing or wrong
        ``key``, a pickle that would run code (refused, never run), states of
        mixed shapes in a folder, a non-numeric dtype, fewer than 2 axes (not
        a sequence of states), no frames, or an empty state. The message is
        one line naming the file, and the frame's file for a folder.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "s.npy"
    >>> np.save(p, np.zeros((5, 3, 2), dtype=np.float32))
    >>> with open_stream(p) as s:
    ...     s.format, s.frames, s.state_shape, s.read(1, 3).shape
    ('npy', 5, (3, 2), (2, 3, 2))
    """
    p = Path(path)
    if not p.exists():
        raise StreamError(f"{p}: no such file or folder")
    if p.is_dir():
        if key is not None:
            raise StreamError(f"{p}: --key applies to one file, not to a folder of frames")
        stream = _open_folder(p)
    else:
        fmt = _SUFFIXES.get(p.suffix.lower())
        if fmt is None:
            known = ", ".join(sorted(_SUFFIXES))
            raise StreamError(f"{p}: unknown format {p.suffix or '(no suffix)'!r}; expected "
                              f"one of {known}, or a folder of .npy frames")
        if not os.access(p, os.R_OK):
            raise StreamError(f"{p}: cannot read the file (permission denied)")
        if fmt in ("npy", "folder") and key is not None:
            raise StreamError(f"{p}: --key applies to .npz, .pt, .safetensors and HDF5 files, "
                              f"not to a .npy")
        opener = {"npy": functools.partial(_open_npy, hash_reads=hash_reads), "npz": _open_npz,
                  "torch": _open_torch, "safetensors": _open_safetensors,
                  "hdf5": _open_hdf5}[fmt]
        try:
            stream = opener(p, key)
        except StreamError:
            raise
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise StreamError(f"{p}: cannot read it as {fmt} ({_one_line(exc)})") from None
    _check_layout(stream)
    return stream


def _check_layout(s: Stream) -> None:
    if s.dtype.kind not in "fiu":
        s.close()
        raise StreamError(f"{s.path}: expected real numeric states, got dtype {s.dtype}")
    if len(s.state_shape) == 0:
        s.close()
        raise StreamError(f"{s.path}: expected a sequence of states, shape (T, *state_shape), "
                          f"got a 1-D array of {s.frames} numbers")
    if s.frames == 0:
        s.close()
        raise StreamError(f"{s.path}: expected a sequence of states, got 0 frames")
    if math.prod(s.state_shape) == 0:
        s.close()
        raise StreamError(f"{s.path}: expected non-empty states, got state shape "
                          f"{s.state_shape}")


def _npy_header(f: Any, where: str) -> tuple[tuple[int, ...], bool, np.dtype]:
    """Shape, Fortran order and dtype of the ``.npy`` whose file object ``f`` is at its start."""
    try:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            return np.lib.format.read_array_header_1_0(f)
        return np.lib.format.read_array_header_2_0(f)
    except ValueError as exc:
        raise StreamError(f"{where}: not a .npy file ({_one_line(exc)})") from None


def _check_plain(dtype: np.dtype, where: str) -> None:
    if dtype.hasobject:
        raise StreamError(f"{where}: holds Python objects (a pickle); refused: only numeric "
                          f"arrays are read")


def _open_npy(p: Path, key: str | None, *, hash_reads: bool = False) -> Stream:
    with open(p, "rb") as f:
        shape, fortran, dtype = _npy_header(f, str(p))
        offset = f.tell()
    _check_plain(dtype, str(p))
    if len(shape) == 0:
        raise StreamError(f"{p}: expected a sequence of states, got a 0-d array")
    frames, state_shape = shape[0], tuple(shape[1:])
    frame_bytes = dtype.itemsize * math.prod(state_shape)
    need = offset + frames * frame_bytes
    size = p.stat().st_size
    if size < need:
        raise StreamError(f"{p}: truncated: the header promises {frames} frames "
                          f"({need} bytes), the file has {size} bytes")
    if fortran and len(state_shape) > 0 and frames > 1:
        return _open_npy_fortran(p, frames, state_shape, dtype)
    fd = os.open(p, os.O_RDONLY)
    hasher = _RunningDigest(p, fd, offset, frame_bytes, frames) if hash_reads else None

    def read(start: int, stop: int) -> Array:
        # pread into a fresh buffer: no map, so the pages read do not stay in this
        # process's resident memory (the kernel's page cache keeps them, shared).
        out = np.empty((stop - start, *state_shape), dtype=dtype)
        buf = memoryview(out.reshape(-1).view(np.uint8))
        want, pos, got = len(buf), offset + start * frame_bytes, 0
        while got < want:
            n = os.preadv(fd, [buf[got:]], pos + got)
            if n <= 0:
                raise StreamError(f"{p}: truncated at frame {start + got // frame_bytes} "
                                  f"(the file changed since it was opened?)")
            got += n
        if hasher is not None:
            hasher.update(start, stop, buf)
        return out

    return Stream(p, "npy", None, frames, state_shape, dtype, read,
                  lambda: os.close(fd), None, None if hasher is None else hasher.hexdigest)


class _RunningDigest:
    """The file's SHA-256, computed from the frames as they are read in order (one pass
    over the disk instead of two); falls back to reading the file when they were not."""

    def __init__(self, path: Path, fd: int, offset: int, frame_bytes: int, frames: int):
        self.path, self.fd, self.offset = path, fd, offset
        self.frame_bytes, self.frames = frame_bytes, frames
        self.h = hashlib.sha256(os.pread(fd, offset, 0))
        self.next = 0  # frames hashed so far

    def update(self, start: int, stop: int, buf: memoryview) -> None:
        if start == self.next:
            self.h.update(buf)
            self.next = stop
        elif start > self.next:
            self.next = -1  # a gap: this running digest cannot be completed

    def hexdigest(self) -> str:
        if self.next != self.frames:
            return file_sha256(self.path)
        h = self.h.copy()
        pos = self.offset + self.frames * self.frame_bytes
        while piece := os.pread(self.fd, 8 << 20, pos):  # bytes after the last frame
            h.update(piece)
            pos += len(piece)
        return h.hexdigest()


def _open_npy_fortran(p: Path, frames: int, state_shape: tuple[int, ...],
                      dtype: np.dtype) -> Stream:
    """A Fortran-ordered ``.npy`` (a frame is not contiguous): a map opened per block and
    closed after it, so its pages leave this process's resident memory."""

    def read(start: int, stop: int) -> Array:
        mm = np.load(p, mmap_mode="r")
        out = np.array(mm[start:stop], order="C")
        del mm  # the last reference: the map is closed now, not at a later collection
        return out

    return Stream(p, "npy", None, frames, state_shape, dtype, read)


def _pick_key(p: Path, key: str | None, keys: list[str], what: str) -> str:
    if key is None:
        if len(keys) == 1:
            return keys[0]
        listed = ", ".join(repr(k) for k in keys[:8]) + (" ..." if len(keys) > 8 else "")
        plural = what[:-1] + "ies" if what == "entry" else what + "s"
        raise StreamError(f"{p}: holds {len(keys)} {plural} ({listed or 'none'}); "
                          f"choose one with --key")
    if key not in keys:
        listed = ", ".join(repr(k) for k in keys[:8]) + (" ..." if len(keys) > 8 else "")
        raise StreamError(f"{p}: no {what} {key!r} (--key); it holds {listed or 'none'}")
    return key


def _open_npz(p: Path, key: str | None) -> Stream:
    zf = zipfile.ZipFile(p)
    members = [n for n in zf.namelist() if n.endswith(".npy")]
    name = _pick_key(p, key, [n[:-4] for n in members], "array") + ".npy"
    with zf.open(name) as f:
        shape, fortran, dtype = _npy_header(f, f"{p}[{name[:-4]}]")
    _check_plain(dtype, f"{p}[{name[:-4]}]")
    if len(shape) == 0:
        raise StreamError(f"{p}: array {name[:-4]!r} is 0-d, not a sequence of states")
    if fortran and shape[0] > 1 and len(shape) > 1:
        raise StreamError(f"{p}: array {name[:-4]!r} is in Fortran order; save it in C order "
                          f"(np.ascontiguousarray) to read it frame by frame")
    frames, state_shape = shape[0], tuple(shape[1:])
    frame_bytes = dtype.itemsize * math.prod(state_shape)
    state = {"f": None, "pos": 0}

    def read(start: int, stop: int) -> Array:
        # A (possibly compressed) member reads forwards only: reopen it to go back.
        if state["f"] is None or start < state["pos"]:
            if state["f"] is not None:
                state["f"].close()
            state["f"] = zf.open(name)
            _npy_header(state["f"], str(p))
            state["pos"] = 0
        f = state["f"]
        if start > state["pos"]:
            _skip(f, (start - state["pos"]) * frame_bytes)
        out = np.empty((stop - start, *state_shape), dtype=dtype)
        buf = memoryview(out.reshape(-1).view(np.uint8))
        got = 0
        while got < len(buf):
            n = f.readinto(buf[got:])
            if not n:
                raise StreamError(f"{p}: array {name[:-4]!r} is truncated at frame "
                                  f"{start + got // frame_bytes}")
            got += n
        state["pos"] = stop
        return out

    def close() -> None:
        if state["f"] is not None:
            state["f"].close()
        zf.close()

    return Stream(p, "npz", name[:-4], frames, state_shape, dtype, read, close)


def _skip(f: Any, nbytes: int) -> None:
    while nbytes > 0:
        piece = f.read(min(nbytes, 8 << 20))
        if not piece:
            return
        nbytes -= len(piece)


def _open_folder(p: Path) -> Stream:
    try:
        files = sorted((e.name for e in os.scandir(p) if e.name.endswith(".npy")
                        and e.is_file()), key=natural_key)
    except OSError as exc:
        raise StreamError(f"{p}: cannot list the folder ({_one_line(exc)})") from None
    if not files:
        raise StreamError(f"{p}: expected a folder of per-frame .npy files, found none")
    shapes = []
    for i, name in enumerate(files):
        where = f"{p}: frame {i} ({name})"
        try:
            with open(p / name, "rb") as f:
                shape, _, dtype = _npy_header(f, where)
        except OSError as exc:
            raise StreamError(f"{where}: cannot read it ({_one_line(exc)})") from None
        _check_plain(dtype, where)
        shapes.append((shape, dtype))
        if (shape, dtype) != shapes[0]:
            raise StreamError(f"{where}: shape {shape} {dtype} differs from frame 0 "
                              f"({files[0]}): {shapes[0][0]} {shapes[0][1]}")
    state_shape, dtype = shapes[0]

    def read(start: int, stop: int) -> Array:
        out = np.empty((stop - start, *state_shape), dtype=dtype)
        for t in range(start, stop):
            try:
                out[t - start] = np.load(p / files[t], allow_pickle=False)
            except (OSError, ValueError) as exc:
                raise StreamError(f"{p}: frame {t} ({files[t]}): cannot read it "
                                  f"({_one_line(exc)})") from None
        return out

    def digest() -> str:
        h = hashlib.sha256()
        for name in files:
            h.update(f"{name}\0{file_sha256(p / name)}\n".encode())
        return h.hexdigest()

    return Stream(p, "folder", None, len(files), tuple(state_shape), dtype, read,
                  _names=files, _digest=digest)


def _import(module: str, extra: str, p: Path) -> Any:
    try:
        return __import__(module)
    except ImportError:
        raise StreamError(f"{p}: reading it needs {module} "
                          f"(pip install 'grassmann_ssr[{extra}]')") from None


def _open_torch(p: Path, key: str | None) -> Stream:
    torch = _import("torch", "torch", p)
    import pickle

    def load(mmap: bool) -> Any:
        with warnings.catch_warnings():
            # torch's notes on a file's pickle protocol would break the one-line errors.
            warnings.simplefilter("ignore", UserWarning)
            return torch.load(p, map_location="cpu", weights_only=True, mmap=mmap)

    try:
        try:
            obj = load(True)  # the zip format maps the tensors' storage: read lazily
        except RuntimeError as exc:
            if "mmap" not in str(exc):
                raise
            obj = load(False)  # the legacy format cannot be mapped
    except pickle.UnpicklingError as exc:
        # weights_only=True refused a global the pickle would call: nothing ran.
        first = str(exc).split("\n")
        why = next((ln.strip() for ln in first if "GLOBAL" in ln or "Unsupported" in ln), "")
        raise StreamError(f"{p}: refused: its pickle would run code, not just hold tensors "
                          f"(torch.load weights_only=True){'; ' + why[:80] if why else ''}"
                          ) from None
    except (RuntimeError, OSError, EOFError, ValueError) as exc:
        raise StreamError(f"{p}: cannot read it with torch.load ({_one_line(exc)})") from None
    if isinstance(obj, dict):
        keys = [str(k) for k in obj]
        obj = obj[_pick_key(p, key, keys, "entry")]
    elif key is not None:
        raise StreamError(f"{p}: --key {key!r} given, but the file holds a "
                          f"{type(obj).__name__}, not a dict")
    if isinstance(obj, torch.Tensor):
        if obj.ndim == 0:
            raise StreamError(f"{p}: holds a 0-d tensor, not a sequence of states")
        frames_of = obj
        frames, state_shape = obj.shape[0], tuple(obj.shape[1:])
        tdtype = obj.dtype

        def read(start: int, stop: int) -> Array:
            return _tensor_to_numpy(frames_of[start:stop], torch)
    elif isinstance(obj, (list, tuple)):
        if not obj:
            raise StreamError(f"{p}: expected a sequence of states, got 0 frames")
        for t, x in enumerate(obj):
            if not isinstance(x, torch.Tensor):
                raise StreamError(f"{p}: frame {t}: expected a tensor, got "
                                  f"{type(x).__name__}")
            if x.shape != obj[0].shape or x.dtype != obj[0].dtype:
                raise StreamError(f"{p}: frame {t}: shape {tuple(x.shape)} {x.dtype} differs "
                                  f"from frame 0: {tuple(obj[0].shape)} {obj[0].dtype}")
        items = obj
        frames, state_shape, tdtype = len(obj), tuple(obj[0].shape), obj[0].dtype

        def read(start: int, stop: int) -> Array:
            return _tensor_to_numpy(torch.stack(list(items[start:stop])), torch)
    else:
        raise StreamError(f"{p}: expected a tensor, a list of tensors or a dict of them, got "
                          f"{type(obj).__name__}")
    if tdtype.is_complex or tdtype == torch.bool:
        raise StreamError(f"{p}: expected real numeric states, got dtype {tdtype}")
    # bfloat16 and float16 are returned as float32 (numpy has no bfloat16).
    dtype = np.dtype(np.float32) if tdtype in (torch.bfloat16, torch.float16) else \
        np.dtype(str(tdtype).removeprefix("torch."))
    return Stream(p, "torch", key, frames, state_shape, dtype, read)


def _tensor_to_numpy(x: Any, torch: Any) -> Array:
    x = x.detach()
    if x.dtype in (torch.bfloat16, torch.float16):
        x = x.to(torch.float32)
    return np.array(x.numpy(), copy=True)


def _open_safetensors(p: Path, key: str | None) -> Stream:
    safe_open = _import("safetensors", "safetensors", p).safe_open
    handle = safe_open(str(p), framework="numpy")
    name = _pick_key(p, key, list(handle.keys()), "tensor")
    sl = handle.get_slice(name)
    shape = tuple(sl.get_shape())
    dtype_name = sl.get_dtype()
    np_dtypes = {"F64": np.float64, "F32": np.float32, "F16": np.float16, "I64": np.int64,
                 "I32": np.int32, "I16": np.int16, "I8": np.int8, "U8": np.uint8}
    if dtype_name not in np_dtypes:
        raise StreamError(f"{p}: tensor {name!r} has dtype {dtype_name}, which NumPy cannot "
                          f"read; store float32 or float64")
    if len(shape) == 0:
        raise StreamError(f"{p}: tensor {name!r} is 0-d, not a sequence of states")

    def read(start: int, stop: int) -> Array:
        return np.array(sl[start:stop], copy=True)

    return Stream(p, "safetensors", name, shape[0], shape[1:], np.dtype(np_dtypes[dtype_name]),
                  read)


def _open_hdf5(p: Path, key: str | None) -> Stream:
    h5py = _import("h5py", "hdf5", p)
    f = h5py.File(p, "r")
    names: list[str] = []
    f.visititems(lambda n, obj: names.append(n) if isinstance(obj, h5py.Dataset) else None)
    try:
        name = _pick_key(p, key.lstrip("/") if key else None, names, "dataset")
    except StreamError:
        f.close()
        raise
    ds = f[name]
    if ds.dtype.kind not in "fiu" or ds.ndim == 0:
        f.close()
        what = f"dtype {ds.dtype}" if ds.ndim else "a 0-d dataset"
        raise StreamError(f"{p}: dataset {name!r} is {what}, not a sequence of numeric states")

    def read(start: int, stop: int) -> Array:
        return np.array(ds[start:stop], copy=True)

    return Stream(p, "hdf5", name, ds.shape[0], tuple(ds.shape[1:]), np.dtype(ds.dtype), read,
                  f.close)


# --------------------------------------------------------------------------- distances


@dataclass
class LaggedDistances:
    """The lagged squared distances of a stream, and how they were measured.

    Attributes
    ----------
    table : ndarray, shape (max_lag, T - max_lag)
        ``table[l - 1, t] = d(S_t, S_(t+l))^2`` (float64).
    metric : str
        ``"projection"`` or ``"frobenius"``.
    coordinates : int or None
        ``s = r (n - r)`` for bases of G(n, r), else None.
    recomputed : int
        Entries the Gram form could not guarantee (see :func:`lagged_sq_distances`),
        recomputed from differences.
    """

    table: Array
    metric: str
    coordinates: int | None
    recomputed: int = 0


def _span_basis(block: Array, span: str, rank: int) -> Array:
    """Top-``rank`` singular subspace of each state's columns (or rows): (B, n, rank)."""
    X = block.astype(np.float64, copy=False)
    if span == "rows":
        X = np.swapaxes(X, 1, 2)
    U, _, _ = np.linalg.svd(X, full_matrices=False)
    return np.ascontiguousarray(U[..., :rank])


def _gram_bound(n_features: int) -> float:
    """Relative bound of the Gram form's error, per unit of ``|a|^2 + |b|^2``.

    In floating point, ``|fl(<a, b>) - <a, b>| <= gamma_n sum |a_i b_i| <= gamma_n |a||b|``
    (Higham, Accuracy and Stability of Numerical Algorithms, 2nd ed., 2002, Eq. 3.5)
    for any order of summation, ``gamma_n = n u / (1 - n u)``; the two norms, the
    product and the two additions of ``|a|^2 + |b|^2 - 2 <a, b>`` then err by at
    most ``(2 gamma_n + 4u)(|a|^2 + |b|^2)``, and the centring subtraction
    (exact for float32 input) by at most ``4u`` of it more.
    """
    gamma = n_features * _U / (1.0 - n_features * _U)
    return 2.0 * gamma + 8.0 * _U


def lagged_sq_distances(
    stream: Stream,
    max_lag: int,
    *,
    metric: str = "auto",
    span: str | None = None,
    rank: int | None = None,
    block: int | None = None,
    method: str = "gram",
    rtol: float = 1e-6,
    progress: Callable[[int], None] | None = None,
) -> LaggedDistances:
    r"""``D[l - 1, t] = d(S_t, S_(t+l))^2`` of a stream on disk, in one pass, bounded memory.

    Parameters
    ----------
    stream : Stream
        From :func:`open_stream`.
    max_lag : int
        The largest lag ``L`` (at least 4, and ``T >= 2 L``).
    metric : {"auto", "projection", "frobenius"}, optional
        As in :func:`grassmann_ssr.theory.diagnose`: "auto" measures the
        stream with ``dist_proj`` when every state is an orthonormal basis
        (n, r) within float64's tolerance, and with the flattened Frobenius
        distance otherwise. "projection" accepts bases orthonormal within the
        tolerance of their stored dtype (``sqrt(eps)``: 3.5e-4 for float32).
    span : {"rows", "columns"}, optional
        Measure each state (N, D) as the span of its top-``rank`` right
        (rows) or left (columns) singular vectors, a point of G(D, rank) or
        G(N, rank), under the projection distance.
    rank : int, optional
        The subspace dimension for ``span`` (required with it), ``1 <= rank <
        n``.
    block : int, optional
        Frames read per block; default: as many as fit 256 MiB in float64,
        and at least ``max_lag`` (and 8). The pass holds two blocks as stored
        and ``max_lag`` plus one block in float64.
    method : {"gram", "difference"}, optional
        Frobenius distances from inner products (one matrix product per block,
        default) or from explicit differences (the reference; slower).
    rtol : float, optional
        The largest relative error the Gram form may have (default 1e-6, far
        below what the variogram fit resolves); an entry whose bound exceeds
        it is recomputed from differences.
    progress : callable, optional
        Called with the number of frames done after each block.

    Returns
    -------
    LaggedDistances

    Raises
    ------
    StreamError
        A stream too short for ``max_lag``, a frame with NaN or Inf (named),
        states that are not bases with ``metric="projection"`` (the frame
        named), a bad ``span``/``rank``, a read error.

    Notes
    -----
    The Frobenius distance is computed as ``|a'|^2 + |b'|^2 - 2 <a', b'>``
    with ``a' = a - c``, ``b' = b - c`` for a reference state ``c`` of the
    block (distances are unchanged by the shift, and the centring keeps the
    norms near the distances, so the form does not cancel). The error of each
    entry is bounded by ``(2 gamma_n + 8u)(|a'|^2 + |b'|^2)`` with
    ``gamma_n = n u / (1 - n u)`` (Higham 2002, Eq. 3.5), which holds for any
    order of summation in the BLAS; an entry whose bound exceeds ``rtol``
    times its value (near-identical states) is recomputed as ``sum (a - b)^2``
    in float64, as :func:`grassmann_ssr.theory.diagnose` computes it. Every
    product accumulates in float64, whatever the stored dtype.
    """
    T = stream.frames
    max_lag = check_int(max_lag, "max_lag")
    if max_lag < 4:
        raise StreamError(f"{stream.path}: --max-lag: expected at least 4 lags, got {max_lag}")
    if T < 2 * max_lag:
        raise StreamError(f"{stream.path}: too short: {T} frames, and lags up to {max_lag} "
                          f"need at least 2 * max_lag = {2 * max_lag} (lower --max-lag, or "
                          f"record at least {2 * max_lag} frames)")
    metric = choice(metric, theory.METRICS, "metric")
    method = choice(method, ("gram", "difference"), "method")
    state_shape = stream.state_shape
    if span is not None:
        span = choice(span, SPANS, "span")
        if len(state_shape) != 2:
            raise StreamError(f"{stream.path}: --span needs states of shape (N, D), got "
                              f"{state_shape}")
        if metric == "frobenius":
            raise StreamError(f"{stream.path}: --span measures subspaces: it takes --metric "
                              f"auto or projection, not frobenius")
        n_span = state_shape[0] if span == "columns" else state_shape[1]
        if rank is None or isinstance(rank, bool) or not 1 <= rank < min(state_shape):
            raise StreamError(f"{stream.path}: --span needs --rank r with 1 <= r < "
                              f"{min(state_shape)} (the states are {state_shape}), got {rank}")
        metric = "projection"
        basis_shape: tuple[int, ...] | None = (n_span, rank)
    elif rank is not None:
        raise StreamError(f"{stream.path}: --rank applies with --span only")
    else:
        maybe_bases = len(state_shape) == 2 and state_shape[0] >= state_shape[1]
        if metric == "projection" and not maybe_bases:
            raise StreamError(f"{stream.path}: --metric projection expects orthonormal bases "
                              f"(T, n, r) with n >= r, got states of shape {state_shape}")
        basis_shape = state_shape if (maybe_bases and metric != "frobenius") else None
    m = T - max_lag
    n_features = math.prod(state_shape)
    if block is None:
        block = max(8, max_lag, (256 << 20) // (8 * n_features))
    block = check_int(block, "block", 1)
    engine = _Engine(stream, max_lag, m, metric, span, rank, basis_shape, method, rtol)
    # One reader thread reads (and hashes) the next block while this one is computed:
    # reading and hashing release the GIL, and the matrix products run meanwhile.
    with ThreadPoolExecutor(1, thread_name_prefix="stream-reader") as pool:
        ahead = pool.submit(stream.read, 0, min(block, T))
        for start in range(0, T, block):
            frames = ahead.result()
            if start + block < T:
                ahead = pool.submit(stream.read, start + block, min(start + 2 * block, T))
            engine.add(start, frames)
            del frames
            if progress is not None:
                progress(min(start + block, T))
    return engine.result()


class _Engine:
    """The one pass: each new block against itself and the last ``max_lag`` frames.

    Up to two tables are filled: the projection one while every frame so far
    is a basis (``metric="auto"`` decides at the end, as ``theory.diagnose``
    does for the whole stream), and the Frobenius one unless the projection
    metric is certain. Blocks hold at least ``max_lag`` frames, so the frames
    kept from the last block are a view of it (no copy).
    """

    def __init__(self, stream: Stream, max_lag: int, m: int, metric: str, span: str | None,
                 rank: int | None, basis_shape: tuple[int, ...] | None, method: str,
                 rtol: float):
        self.stream, self.L, self.m = stream, max_lag, m
        self.metric, self.span, self.rank, self.method = metric, span, rank, method
        self.rtol = rtol
        self.want_proj = basis_shape is not None
        self.want_frob = metric == "frobenius" or (metric == "auto" and span is None)
        self.proj = np.zeros((max_lag, m)) if self.want_proj else None
        self.frob = np.zeros((max_lag, m)) if self.want_frob else None
        self.prev_raw: Array | None = None    # the last max_lag frames as stored, (L, n)
        self.prev_basis: Array | None = None  # ... and as bases (projection)
        self.recomputed = 0
        self.bound = _gram_bound(math.prod(stream.state_shape))
        # The Gram form's reference state and the kept frames centred on it.
        self.c: Array | None = None
        self.c_age = 0
        self.recentre = 8 * max_lag
        self.prev_c: Array | None = None
        self.prev_norms: Array | None = None
        self._buffers: list[Array | None] = [None, None]
        self._turn = 0
        self.basis_shape = basis_shape

    def _pairs(self, start: int, count: int, have_prev: int
               ) -> tuple[Array, Array, Array, Array]:
        """Lag index, row ``t``, and the positions in ``[prev, new]`` of ``t`` and of
        ``j = t + l``, for the pairs with ``j`` in this block and ``t < m``."""
        J, LAG = np.meshgrid(np.arange(start, start + count), np.arange(1, self.L + 1),
                             indexing="ij")
        t = J - LAG
        ok = (t >= 0) & (t < self.m)
        J, LAG, t = J[ok], LAG[ok], t[ok]
        base = start - have_prev  # global index of position 0 of [prev, new]
        return LAG - 1, t, t - base, J - base

    def add(self, start: int, frames: Array) -> None:
        count = len(frames)
        flat = frames.reshape(count, -1)
        if flat.dtype.kind == "f":
            bad = ~np.isfinite(flat).all(axis=1)
            if bad.any():
                t = start + int(np.flatnonzero(bad)[0])
                raise StreamError(f"{self.stream.path}: {self.stream.frame_name(t)}: NaN or "
                                  f"Inf in the state")
        have_prev = 0 if self.prev_raw is None else len(self.prev_raw)
        li, t, pt, pj = self._pairs(start, count, have_prev)
        if self.want_proj:
            self._add_projection(start, frames, li, t, pt, pj)
        if self.want_frob and len(t):
            self._add_frobenius(flat, li, t, pt, pj)
        if start + count >= self.m + self.L:
            return  # the last block: nothing more to compare with
        if count >= self.L or self.prev_raw is None:
            self.prev_raw = flat[-self.L:]
        else:  # a block shorter than max_lag: keep the last L frames (a copy of them alone)
            drop = max(0, len(self.prev_raw) + count - self.L)
            self.prev_raw = np.concatenate([self.prev_raw[drop:], flat])

    def _add_projection(self, start: int, frames: Array, li: Array, t: Array, pt: Array,
                        pj: Array) -> None:
        if self.span is not None:
            B = np.stack([_span_basis(x, self.span, self.rank) for x in frames])
        else:
            if self.prev_basis is None and self.metric == "auto":
                # The first state alone decides most streams (token states) cheaply.
                try:
                    check_basis(frames[0].astype(np.float64), "state")
                except ValueError:
                    self.want_proj, self.proj = False, None
                    return
            B = frames.astype(np.float64, copy=False)
            # "auto" asks what theory.diagnose asks of the whole stream (float64's
            # tolerance after conversion); "projection" the stored dtype's.
            atol = None if self.metric == "auto" else float(np.sqrt(np.finfo(
                frames.dtype if frames.dtype.kind == "f" else np.float64).eps))
            t_bad = _first_non_basis(B, atol)
            if t_bad is not None:
                if self.metric == "projection":
                    raise StreamError(
                        f"{self.stream.path}: {self.stream.frame_name(start + t_bad)}: not an "
                        f"orthonormal basis (--metric projection); use --metric frobenius or "
                        f"--span")
                self.want_proj, self.proj, self.prev_basis = False, None, None
                return
        W = B if self.prev_basis is None else np.concatenate([self.prev_basis, B])
        if len(t):
            d = dist_proj(W[pt], W[pj], check=False)
            self.proj[li, t] = d * d
        self.prev_basis = np.array(W[-self.L:], copy=True)

    def _add_frobenius(self, flat: Array, li: Array, t: Array, pt: Array, pj: Array) -> None:
        prev = self.prev_raw if self.prev_raw is not None else flat[:0]
        p = len(prev)
        if self.method == "difference":
            self.frob[li, t] = _diff_sq(prev, flat, pt, pj)
            return
        # Centre on a reference state c, in float64 (one pass converts and shifts the new
        # frames; the kept ones were centred when they were new). c is renewed every
        # `recentre` frames, so that it stays near the states it is subtracted from.
        if self.c is None or self.c_age >= self.recentre:
            c = flat[0].astype(np.float64)
            if self.prev_c is not None:
                self.prev_c += self.c - c  # in place: a view of the other buffer
                self.prev_norms = np.einsum("ij,ij->i", self.prev_c, self.prev_c)
            self.c, self.c_age = c, 0
        self.c_age += len(flat)
        # Two float64 buffers in turn (the kept frames are a view of the other one):
        # fresh 300 MB arrays per block would pay their page faults again each time.
        self._turn ^= 1
        buf = self._buffers[self._turn]
        if buf is None or buf.shape[0] < len(flat):
            buf = self._buffers[self._turn] = np.empty((len(flat), flat.shape[1]))
        Wn = buf[: len(flat)]
        np.subtract(flat, self.c, out=Wn)
        nn = np.einsum("ij,ij->i", Wn, Wn)
        Wp = self.prev_c if self.prev_c is not None else Wn[:0]
        norms = np.concatenate([self.prev_norms, nn]) if p else nn
        # Two float64 products: the new frames against the kept ones and against themselves.
        from_prev = pt < p
        G_prev = Wn @ Wp.T if p else None
        G_new = Wn @ Wn.T
        cross = np.empty(len(pt))
        if p:
            cross[from_prev] = G_prev[pj[from_prev] - p, pt[from_prev]]
        cross[~from_prev] = G_new[pj[~from_prev] - p, pt[~from_prev] - p]
        value = norms[pt] + norms[pj] - 2.0 * cross
        err = self.bound * (norms[pt] + norms[pj])
        redo = ~(value * self.rtol >= err)  # not guaranteed to rtol (also value <= 0)
        if redo.any():
            value[redo] = _diff_sq(prev, flat, pt[redo], pj[redo])
            self.recomputed += int(redo.sum())
        self.frob[li, t] = value
        if len(flat) >= self.L or self.prev_c is None:
            self.prev_c, self.prev_norms = Wn[-self.L:], nn[-self.L:]
        else:  # a block shorter than max_lag: a copy of the last L frames alone
            drop = max(0, len(self.prev_c) + len(flat) - self.L)
            self.prev_c = np.concatenate([self.prev_c[drop:], Wn])
            self.prev_norms = np.concatenate([self.prev_norms[drop:], nn])

    def result(self) -> LaggedDistances:
        if self.want_proj:
            n, r = self.basis_shape
            return LaggedDistances(self.proj, "projection", r * (n - r) if n > r else None)
        return LaggedDistances(self.frob, "frobenius", None, self.recomputed)


def _diff_sq(prev: Array, new: Array, pt: Array, pj: Array) -> Array:
    """``sum (S_j - S_t)^2`` per pair, in float64 (positions in ``[prev, new]``)."""
    p = len(prev)
    out = np.empty(len(pt))
    for i, (a, b) in enumerate(zip(pt, pj, strict=True)):
        x = (new[b - p] if b >= p else prev[b]).astype(np.float64)
        x -= new[a - p] if a >= p else prev[a]
        out[i] = np.dot(x, x)
    return out


def _first_non_basis(B: Array, atol: float | None) -> int | None:
    """Position of the first state of ``B`` that is not an orthonormal basis, or None.

    The first state alone is checked first: a stream of other states (token
    states) is then told apart at the cost of one Gram matrix.
    """
    for part in (B[:1], B):
        try:
            check_basis(part, "states", atol=atol)
        except ValueError:
            for i in range(len(part)):
                try:
                    check_basis(part[i], "state", atol=atol)
                except ValueError:
                    return i
    return None


def diagnose_stream(
    stream: Stream,
    *,
    max_lag: int | None = None,
    metric: str = "auto",
    span: str | None = None,
    rank: int | None = None,
    n_boot: int = 200,
    block: int | None = None,
    rng: Any = 0,
    chunk: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> tuple[theory.Diagnosis, LaggedDistances]:
    """:func:`grassmann_ssr.theory.diagnose` of a stream on disk, in bounded memory.

    Parameters
    ----------
    stream : Stream
        From :func:`open_stream`.
    max_lag, metric, n_boot, block, rng
        As in :func:`grassmann_ssr.theory.diagnose` (``max_lag`` defaults to
        ``min(64, T // 4)``).
    span, rank, chunk, progress
        As ``span``, ``rank``, ``block`` and ``progress`` of
        :func:`lagged_sq_distances`.

    Returns
    -------
    (Diagnosis, LaggedDistances)

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from grassmann_ssr import trajectories
    >>> tr = trajectories.make_trajectory("smooth", 16, 2, 600, rng=0, speed=0.002,
    ...                                   drift=[trajectories.IIDNoise(0.01)])
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "bases.npy"
    >>> np.save(p, tr.observed)
    >>> with open_stream(p) as s:
    ...     d, D = diagnose_stream(s, n_boot=0)
    >>> d.best_window["raw"] == theory.diagnose(tr.observed, n_boot=0).best_window["raw"]
    True
    """
    T = stream.frames
    max_lag = min(64, T // 4) if max_lag is None else check_int(max_lag, "max_lag")
    if max_lag < 4:
        raise StreamError(f"{stream.path}: too short: {T} frames give max_lag = T // 4 = "
                          f"{max_lag}, and the variogram needs at least 4 lags (16 frames)")
    n_boot = check_int(n_boot, "n_boot", 0)
    g = as_generator(rng)
    D = lagged_sq_distances(stream, max_lag, metric=metric, span=span, rank=rank, block=chunk,
                            progress=progress)
    d = theory.diagnose_distances(D.table, metric=D.metric, coordinates=D.coordinates,
                                  n_boot=n_boot, block=block, rng=g)
    return d, D

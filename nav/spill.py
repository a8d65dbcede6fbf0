"""Arrays kept on disk past a bounded memory: the long outputs of a replay over blocks (:mod:`nav.stream_replay`).

Interface::

    store = Spill(limit_bytes=SPILL_BYTES)    # a temporary folder, made when first needed
    col = store.column()                       # rows appended: col.add(rows); col.whole() -> the rows, one array
    a = store.put(array)                       # the array moved to disk: a read-only array of the same values
    store.release()                            # the pages of the arrays on disk dropped from this process
    b = map_rows(store, f, a)                  # f over a's rows piece by piece, into a column (f(a) without a store)
    store.close()                              # the folder removed (the arrays handed out stay valid)

An array on disk is a file in the store's folder, written with ``ndarray.tofile``, mapped read-only
(``mmap.ACCESS_READ``) and given as a numpy array over the mapping (``np.frombuffer``): its values are the
ones written, bit for bit, its dtype and shape too; writing into it raises. The file is unlinked as soon as
it is mapped (the kernel keeps a file while a mapping of it exists): no file outlives the process, and the
disk is given back when the last array over it is freed. The folder is made with :func:`tempfile.mkdtemp`
(``$TMPDIR``, else /tmp; a tmpfs there holds the files in memory: point ``TMPDIR`` at a disk).

Memory. A :meth:`Spill.column` holds at most ``limit_bytes`` of rows in memory: past that its rows are
appended to its file, never mapped while rows are added. The kernel counts the pages of a mapping that the
process has read in its resident size (VmRSS, and the peak VmHWM) until they are let go: :meth:`release`
(``madvise(MADV_DONTNEED)`` on each mapping, read-only and backed by a file: the data stay in the file and
the page cache, and a later read maps them again, from the cache) gives them back, so what the process holds
of the arrays on disk is what it read since the last release. Clean pages of a file are the first the kernel
takes back when memory is short, even unreleased.

``limit_bytes=None``: nothing is written (a column is one growing array in memory, ``put`` gives the array
itself); ``limit_bytes=0``: every row goes to disk (the tests' forced spill).

Threads: several threads may use one store, each with columns of its own (a column is one thread's); the
store's file names and its lists of mappings are changed under a lock.
"""

from __future__ import annotations

import mmap
import os
import shutil
import tempfile
import threading
import weakref

import numpy as np

#: the bytes of rows a column holds in memory before it writes them to its file (the block replay's columns:
#: about 100, so at most 25 MB in all: at 1 MB a column a 10 Hz one took 3.6 hours to fill, and the peak of a
#: day's replay was 75 MB over an hour's); an array smaller than this is not moved to disk by put()
SPILL_BYTES = 2**18
#: the rows of a piece of :func:`map_rows` (65536 rows of 21 doubles: 11 MB)
PIECE_ROWS = 65536


def _on_disk(a: np.ndarray) -> bool:
    """Whether ``a`` is a view of an array this module mapped (already on disk: nothing to move)."""
    b = a
    while isinstance(b, np.ndarray):
        b = b.base
    if isinstance(b, memoryview):      # np.frombuffer's base: a view of the mapping
        b = b.obj
    return isinstance(b, mmap.mmap)


def _malloc_trim():
    """glibc's ``malloc_trim`` (None elsewhere: musl, macOS, Windows)."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        f = libc.malloc_trim
    except (OSError, AttributeError):
        return None
    f.argtypes, f.restype = [ctypes.c_size_t], ctypes.c_int
    return f


_TRIM = _malloc_trim()
#: every mapping made, of every store (:func:`release_mapped`: the arrays over them outlive their store)
_ALL_MAPS: list = []
#: held while a store names a file or a list of mappings changes: the methods of a block replay step in threads of
#: their own, each with columns of the one store (nav.stream_replay)
_LOCK = threading.RLock()


def trim_heap() -> None:
    """The C heap's free pages given back to the system (glibc ``malloc_trim(0)``; nothing elsewhere).

    numpy's arrays of a few hundred kB to tens of MB come from the heap (glibc raises its mmap threshold
    when large blocks are freed): freed, their pages stay the process's until the heap is trimmed, which a
    run freeing block after block leaves to chance (about 100 MB of the 6 h set's replay, more for longer).
    """
    if _TRIM is not None:
        _TRIM(0)


class Spill:
    """A store of arrays on disk past ``limit_bytes`` in memory (module docstring)."""

    def __init__(self, limit_bytes: int | None = SPILL_BYTES, folder: str | os.PathLike | None = None):
        self.limit_bytes = None if limit_bytes is None else max(0, int(limit_bytes))
        self.parent = folder
        self.folder: str | None = None
        self.maps: list[weakref.ref] = []
        self.count = 0
        self.bytes_written = 0
        self._finalizer = None

    def _path(self) -> str:
        with _LOCK:
            if self.folder is None:
                self.folder = tempfile.mkdtemp(prefix="seatrial-spill-", dir=self.parent)
                self._finalizer = weakref.finalize(self, shutil.rmtree, self.folder, True)
            self.count += 1
            return os.path.join(self.folder, f"{self.count:06d}.bin")

    def _map(self, path: str, dtype: np.dtype, shape: tuple) -> np.ndarray:
        """The rows in ``path`` as a read-only array over a mapping of it; the file unlinked."""
        n = int(np.prod(shape, dtype=np.int64))
        if n == 0:
            os.remove(path)
            return np.empty(shape, dtype)
        with open(path, "rb") as f:
            mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            os.remove(path)
        except OSError:        # a system that keeps a mapped file: removed with the folder
            pass
        with _LOCK:
            self.maps.append(weakref.ref(mm))
            _ALL_MAPS.append(self.maps[-1])
        a = np.frombuffer(mm, dtype=dtype, count=n).reshape(shape)
        return a

    def put(self, a) -> np.ndarray:
        """``a`` on disk (a read-only array of the same dtype, shape and values), or ``a`` itself when it is small
        (under ``limit_bytes``), not a numeric array, or on disk already."""
        a = np.asarray(a)
        if self.limit_bytes is None or a.dtype.hasobject or a.size == 0 or _on_disk(a):
            return a
        if self.limit_bytes and a.nbytes < self.limit_bytes:
            return a
        path = None
        try:
            path = self._path()
            np.ascontiguousarray(a).tofile(path)
        except OSError as exc:
            raise _failed(exc, path or self.parent or tempfile.gettempdir(), self.limit_bytes) from exc
        with _LOCK:
            self.bytes_written += a.nbytes
        return self._map(path, a.dtype, a.shape)

    def column(self) -> Column:
        return Column(self)

    def release(self, trim: bool = True) -> None:
        """Every mapping's pages dropped from this process (they stay in the file and the page cache), and the
        free memory at the top and in the middle of the C heap given back to the system (:func:`trim_heap`;
        ``trim`` False: not the heap)."""
        if trim:
            trim_heap()
        with _LOCK:
            self.maps = _drop_pages(self.maps)

    def close(self) -> None:
        """The folder removed; the arrays handed out stay valid (their files are unlinked, their mappings kept)."""
        if self._finalizer is not None:
            self._finalizer()
        self.folder = None


def release_mapped() -> None:
    """The pages read of every array on disk still alive let go (as :meth:`Spill.release`, without the heap's
    trim, whatever store made it, closed or not): for code that reads long arrays it was handed, which may be
    on disk, not knowing the store (:mod:`nav.evaluate` reading a day of truth a piece at a time, the
    recording of a streamed replay). Nothing when no array on disk is alive."""
    with _LOCK:
        _ALL_MAPS[:] = _drop_pages(_ALL_MAPS)


def _drop_pages(refs: list) -> list:
    """``madvise(MADV_DONTNEED)`` on each mapping of ``refs`` (weak references) still open; the ones alive."""
    alive = []
    for ref in refs:
        mm = ref()
        if mm is None or mm.closed:
            continue
        mm.madvise(mmap.MADV_DONTNEED)
        alive.append(ref)
    return alive


def map_rows(store: Spill | None, f, a, rows: int = PIECE_ROWS) -> np.ndarray:
    """``f(a)`` for an ``f`` that works row by row (``f(a[i:j])`` is ``f(a)[i:j]``, bit for bit: numpy's
    elementwise functions), without ``a`` and ``f(a)`` in memory at once: ``f`` over pieces of ``rows`` rows
    into a column of ``store`` (on disk past its limit), the pages read of the arrays on disk let go after
    each piece (:meth:`Spill.release`, the heap not trimmed). ``store`` None or without a limit: ``f(a)``."""
    if store is None or store.limit_bytes is None or len(a) <= rows:
        return f(a)
    col = store.column()
    for i in range(0, len(a), rows):
        col.add(f(a[i:i + rows]))
        store.release(trim=False)
    return col.whole()


def rows_around(xp, first, last) -> slice:
    """The rows of a sorted ``xp`` that ``np.interp`` reads for values in [first, last]: from the one at or before
    ``first`` to the one at or after ``last`` (numpy's interp takes a value from the two rows around it only, or
    the end rows outside ``xp``)."""
    return slice(max(int(np.searchsorted(xp, first, "right")) - 1, 0),
                 min(int(np.searchsorted(xp, last, "left")) + 1, len(xp)))


def interp_sorted(x, xp, fp, rows: int = PIECE_ROWS) -> np.ndarray:
    """``np.interp(x, xp, fp)``, bit for bit, for ``x`` sorted (non-decreasing), over pieces of ``rows`` of ``x``:
    each piece reads only the rows of ``xp`` and ``fp`` from the one at or before its first time to the one at
    or after its last (numpy's interp takes a value from the two rows around it only, or the end rows outside
    ``xp``), the pages read of the arrays on disk let go after each (:func:`release_mapped`)."""
    x = np.asarray(x)
    n = len(xp)
    if len(x) <= rows or n < 2:
        return np.interp(x, xp, fp)
    out = np.empty(len(x), np.result_type(np.asarray(fp[:1]).dtype, np.float64))
    for a in range(0, len(x), rows):
        q = x[a:a + rows]
        near = rows_around(xp, q[0], q[-1])
        out[a:a + len(q)] = np.interp(q, xp[near], fp[near])
        release_mapped()
    return out


def unwrap_rows(p, rows: int = PIECE_ROWS, carry=None, with_carry: bool = False):
    """``np.unwrap(p, axis=0)`` (period 2 pi), bit for bit, computed piece by piece: numpy's steps on each piece
    of ``rows`` rows, the corrections' running sum carried from piece to piece (the one cumulative sum, its
    additions in the same order), so that the temporaries are a piece's, not five arrays the size of ``p``.

    ``carry``: ``p`` continues a column unwrapped before, its first row that part's last, and ``carry`` the
    running sum there (what ``with_carry`` gives: ``(unwrapped, the running sum at the last row)``); the rows
    after the first are then the whole column's unwrapped values."""
    p = np.asarray(p) if not isinstance(p, np.ndarray) else p
    n = len(p)
    if n <= rows + 1 and carry is None and not with_carry:
        return np.unwrap(p, axis=0)
    period = 2 * np.pi
    high = period / 2
    low = -high
    up = np.empty(p.shape, np.result_type(p.dtype, period))
    if n:
        up[0] = p[0] if carry is None else p[0] + carry
    for a in range(0, n - 1, rows):
        b = min(a + rows, n - 1)
        seg = p[a:b + 1]
        dd = np.diff(seg, axis=0)
        ddmod = np.mod(dd - low, period) + low
        np.copyto(ddmod, high, where=(ddmod == low) & (dd > 0))
        ph = ddmod - dd
        np.copyto(ph, 0, where=abs(dd) < high)
        if carry is None:
            cs = ph.cumsum(axis=0)
        else:                      # the running sum continued: carry + ph[0], then + ph[1], ... as one cumsum adds
            ph[0] += carry
            cs = ph.cumsum(axis=0)
        up[a + 1:b + 1] = seg[1:] + cs
        carry = cs[-1].copy()
        release_mapped()           # p on disk (the block replay's): the pages of this piece let go
    return (up, carry) if with_carry else up


def _failed(exc: OSError, path: str | None, limit_bytes: int) -> OSError:
    """The error of a write to the spill folder, naming the file, the store's own limit (``limit_bytes``, B) and
    what to do (a full disk, a read-only /tmp)."""
    why = exc.strerror or str(exc)
    if limit_bytes <= 0:
        past = "row by row"
    elif limit_bytes % 1024 == 0:
        past = f"past {limit_bytes >> 10} kB a column"
    else:
        past = f"past {limit_bytes} bytes a column"
    return OSError(exc.errno, f"{why} (replay's results go to disk {past}; point TMPDIR at a disk with room)", path)


class Column:
    """Rows of one dtype and row shape appended; in memory up to the store's ``limit_bytes``, then on disk.

    :meth:`whole` gives every row added, in order (what ``np.concatenate`` of the parts gives, dtype and
    all), and ends the column (an :meth:`add` after it is an error). Until then nothing of its file is
    mapped: adding rows costs the memory of its buffer only.
    """

    def __init__(self, store: Spill):
        self.store = store
        self.buf: np.ndarray | None = None     # the rows in memory (capacity len(buf), rows n)
        self.n = 0
        self.path: str | None = None           # the file of the rows written (rows on_disk)
        self.file = None
        self.on_disk = 0
        self.done = False
        self.dtype, self.tail = None, ()

    def _write(self, rows: np.ndarray) -> None:
        try:
            if self.file is None:
                self.path = self.store._path()
                self.file = open(self.path, "wb")
            np.ascontiguousarray(rows).tofile(self.file)
        except OSError as exc:
            raise _failed(exc, self.path or self.store.parent or tempfile.gettempdir(), self.store.limit_bytes) from exc
        self.on_disk += len(rows)
        with _LOCK:
            self.store.bytes_written += rows.nbytes

    def add(self, rows) -> None:
        if self.done:
            raise RuntimeError("Column.add: the column was given whole already")
        a = np.asarray(rows)
        if self.buf is None:
            self.dtype, self.tail = a.dtype, a.shape[1:]
            row_bytes = max(1, a.dtype.itemsize * int(np.prod(a.shape[1:], dtype=np.int64)))
            limit = self.store.limit_bytes
            cap = max(16, len(a)) if limit is None else max(1, limit // row_bytes)
            self.buf = np.empty((cap,) + a.shape[1:], a.dtype)
        elif a.shape[1:] != self.buf.shape[1:]:
            raise ValueError(f"Column: rows of shape {a.shape[1:]} after {self.buf.shape[1:]}")
        m = len(a)
        if self.store.limit_bytes is None:
            if self.n + m > len(self.buf):        # in memory only: the capacity grows by half (realloc in place)
                self.buf.resize((max(self.n + m, int(1.5 * len(self.buf))),) + self.buf.shape[1:], refcheck=False)
        elif self.n + m > len(self.buf):          # full: the buffer's rows, then rows too many for it, to disk
            if self.n:
                self._write(self.buf[: self.n])
                self.n = 0
            if m > len(self.buf):
                self._write(a)
                return
        self.buf[self.n: self.n + m] = a
        self.n += m

    def whole(self) -> np.ndarray | None:
        """Every row added (None when nothing was), on disk if any row went there; the column ends here."""
        if self.done:
            raise RuntimeError("Column.whole: already given")
        self.done = True
        buf, self.buf = self.buf, None
        if buf is None:
            return None
        if self.file is None:                  # all in memory: the buffer cut to its rows, in place
            buf.resize((self.n,) + buf.shape[1:], refcheck=False)
            return buf
        if self.n:
            self._write(buf[: self.n])
        del buf
        self.file.close()
        self.file = None
        return self.store._map(self.path, self.dtype, (self.on_disk,) + self.tail)


__all__ = ["PIECE_ROWS", "SPILL_BYTES", "Column", "Spill", "interp_sorted", "map_rows", "release_mapped", "unwrap_rows"]

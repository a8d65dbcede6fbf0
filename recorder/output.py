"""The recording's output files: crash safety, rotation, full disk.

:class:`Output` writes through :class:`schemas.dataset.DatasetWriter` onto an
unbuffered file (:class:`_SafeFile`): the mcap writer hands the OS whole
records at a time (a chunk, its message indexes, a metadata record), so
after every successful write the file ends on a record boundary, and that
offset is remembered.

- ``flush()`` closes the chunk in progress and fsyncs; the recorder calls it
  at least twice a second of wall time, so a SIGKILL or a power cut loses at
  most that much (``seatrial recover`` indexes what is left).
- Rotation by size or duration closes the file (summary, footer) and opens
  the next one between two messages: nothing is lost or written twice.
- A full disk (ENOSPC, EDQUOT, or EFBIG from a file size limit): the file is
  cut back to the last record boundary and ended with a DataEnd and a footer
  (no summary: 50 bytes, where the cut-off chunk freed more), so it stays a
  valid MCAP; then :class:`recorder.errors.DiskFullError` stops the recording.
"""

from __future__ import annotations

import errno
import os
import pathlib
import time

from mcap.data_stream import RecordBuilder
from mcap.records import DataEnd, Footer

from recorder.errors import DiskFullError, OutputError
from recorder.processor import write_message
from schemas.dataset import MCAP_MAGIC, DatasetWriter

_FULL = {errno.ENOSPC, errno.EFBIG, errno.EDQUOT}


def _end_of_file_bytes() -> bytes:
    b = RecordBuilder()
    DataEnd(data_section_crc=0).write(b)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(b)
    return b.end() + MCAP_MAGIC


def check_output_path(path, *, overwrite: bool = False, source=None) -> None:
    """Refuse an output path before any work, naming it as the user gave it.

    A folder, a missing or non-folder parent, the input file itself (``source``)
    and, without ``overwrite``, an existing file are each one line
    (:class:`recorder.errors.OutputError`; the input itself is a ValueError).
    """
    name = os.fspath(path)
    p = pathlib.Path(path)
    if p.is_dir():
        raise OutputError(name, "is a directory")
    if source is not None:
        try:
            same = p.exists() and os.path.samefile(source, p)
        except OSError:
            same = False
        if same:
            raise ValueError(f"{name}: the output must not be the input file")
    parent = p.parent
    if not parent.exists():
        raise OutputError(name, "the output folder does not exist")
    if not parent.is_dir():
        raise OutputError(name, f"{parent} is not a folder")
    if (p.exists() or p.is_symlink()) and not overwrite:
        raise OutputError(name, "already exists; choose another name (or --overwrite)")


class _SafeFile:
    """An unbuffered binary file that knows its last complete write."""

    def __init__(self, path: str, overwrite: bool = False):
        self.name = path
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
        self.fd = os.open(path, flags, 0o644)
        self.offset = 0
        self.good = 0

    def write(self, data) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self.fd, view)
            self.offset += n
            view = view[n:]
        self.good = self.offset
        return len(data)

    def tell(self) -> int:
        return self.offset

    def flush(self) -> None:
        pass

    def fileno(self) -> int:
        return self.fd

    def salvage(self) -> bool:
        """Cut back to the last complete write and end the file; True if the end fits."""
        try:
            os.ftruncate(self.fd, self.good)
        except OSError:
            return False
        try:
            tail = _end_of_file_bytes()
            if os.pwrite(self.fd, tail, self.good) != len(tail):
                os.ftruncate(self.fd, self.good)
                return False
            os.fsync(self.fd)
            return True
        except OSError:
            try:
                os.ftruncate(self.fd, self.good)
            except OSError:
                pass
            return False

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


def rotated_name(base: str | os.PathLike, index: int) -> str:
    """File ``index`` of a rotated recording: ``<stem>-000.mcap``, ``<stem>-001.mcap``, ... beside ``base``."""
    base = pathlib.Path(base)
    return str(base.with_name(f"{base.stem}-{index:03d}{base.suffix or '.mcap'}"))


class Output:
    """The recording's file(s).

    Parameters
    ----------
    path : output path; with rotation, files are ``<stem>-000.mcap``, ``-001``, ...
    rotate_bytes : int, start a new file past this size (0: never)
    rotate_seconds : float, s, start a new file after this much wall time (0: never)
    fsync : bool, fsync on every flush
    on_open : callable(DatasetWriter, index) that writes each new file's metadata
    overwrite : bool, replace existing files (default: refuse, a recording is never overwritten by accident)
    chunk_seconds : float, s of data time after which a chunk is closed (besides every flush)
    """

    def __init__(self, path: str | os.PathLike, *, rotate_bytes: int = 0, rotate_seconds: float = 0.0,
                 fsync: bool = True, on_open=None, monotonic=time.monotonic_ns, overwrite: bool = False,
                 chunk_seconds: float = 1.0):
        self.base = pathlib.Path(path)
        self.rotate_bytes = int(rotate_bytes)
        self.rotate_ns = int(rotate_seconds * 1e9)
        self.fsync = fsync
        self.on_open = on_open
        self.overwrite = overwrite
        self.chunk_seconds = chunk_seconds
        self._mono = monotonic
        self.files: list[str] = []
        self.index = -1
        self._file: _SafeFile | None = None
        self._dw: DatasetWriter | None = None
        self._opened_mono = 0
        self.messages = 0
        self._done_bytes = 0
        self.failed: str | None = None
        if not self.base.parent.is_dir():
            raise OutputError(str(self.base), "the output folder does not exist")
        if self.base.is_dir():
            raise OutputError(os.fspath(path), "is a directory")
        self._open_next()

    @property
    def rotating(self) -> bool:
        return bool(self.rotate_bytes or self.rotate_ns)

    @property
    def current(self) -> str:
        return self.files[-1] if self.files else str(self.base)

    def _name(self, index: int) -> str:
        if not self.rotating:
            return str(self.base)
        return rotated_name(self.base, index)

    def _open_next(self) -> None:
        self.index += 1
        name = self._name(self.index)
        try:
            self._file = _SafeFile(name, self.overwrite)
        except FileExistsError:
            raise OutputError(name, "already exists; choose another name (or --overwrite)") from None
        except OSError as exc:
            raise self._error(exc, name) from None
        self.files.append(name)
        self._opened_mono = self._mono()
        try:
            self._dw = DatasetWriter(self._file, fsync=self.fsync, chunk_seconds=self.chunk_seconds)
            if self.on_open is not None:
                self.on_open(self._dw, self.index)
            self._dw.flush()
        except OSError as exc:
            raise self._fail(exc) from None

    def _error(self, exc: OSError, name: str) -> OutputError:
        if exc.errno in _FULL:
            return DiskFullError(name, f"disk full ({exc.strerror}): cannot create the file")
        return OutputError(name, exc.strerror or str(exc))

    def _fail(self, exc: OSError) -> OutputError:
        """The write failed: keep the file valid up to its last record, then report."""
        f = self._file
        ended = f.salvage()
        size = f.good
        f.close()
        self._dw = None
        state = "closed and valid" if ended else "cut at its last complete record (run `seatrial recover`)"
        what = f"{size / 1e6:.2f} MB written, the file is {state}"
        if exc.errno in _FULL:
            reason = "file size limit reached" if exc.errno == errno.EFBIG else "disk full"
            err = DiskFullError(f.name, f"{reason} ({exc.strerror}); recording stopped, {what}")
        else:
            err = OutputError(f.name, f"write failed ({exc.strerror or exc}); recording stopped, {what}")
        self.failed = str(err)
        return err

    # ---- writing

    def write(self, topic: str, message, log_time_ns: int) -> None:
        dw = self._dw
        if dw is None:
            raise OutputError(self.current, "the output is closed")
        try:
            if topic == "/gnss/fix":
                write_message(dw, topic, message, log_time_ns)  # an invalid GNSS fix is not mirrored to the map
            else:  # everything else as write_message would (one call less a message: the recorder's hot path)
                dw.write(topic, message, log_time_ns)
        except OSError as exc:
            raise self._fail(exc) from None
        self.messages += 1

    def due_rotation(self) -> bool:
        if self.rotate_bytes and self._file.offset >= self.rotate_bytes:
            return True
        return bool(self.rotate_ns and self._mono() - self._opened_mono >= self.rotate_ns)

    def rotate(self) -> str:
        """Finish the current file and open the next; returns the new name."""
        self._finish_current()
        self._open_next()
        return self.current

    def flush(self) -> None:
        if self._dw is None:
            return
        try:
            self._dw.flush()
        except OSError as exc:
            raise self._fail(exc) from None

    def _finish_current(self) -> None:
        dw, f = self._dw, self._file
        if dw is None:
            return
        try:
            dw.close()  # summary + footer (+ fsync)
        except OSError as exc:
            raise self._fail(exc) from None
        self._done_bytes += f.offset
        f.close()
        self._dw = None

    def close(self) -> None:
        self._finish_current()

    def abort(self) -> None:
        """Stop without a summary (after an error elsewhere): end the file at its last record."""
        if self._dw is not None:
            try:
                self._dw.flush()
            except OSError:
                pass
            self._file.salvage()
            self._file.close()
            self._dw = None

    def disk_free(self) -> int:
        try:
            st = os.statvfs(self.base.parent)
            return st.f_bavail * st.f_frsize
        except OSError:
            return 0

    def bytes_written(self) -> int:
        """Bytes written over every file of the recording."""
        return self._done_bytes + self.size()

    def size(self) -> int:
        return self._file.offset if self._file is not None else 0


__all__ = ["Output", "check_output_path"]

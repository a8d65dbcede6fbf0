"""A vendor's log files into a dataset, through the protocol's own decoder.

:func:`import_files` is what ``seatrial import <protocol> FILE... -o out.mcap``
runs: each file is read in blocks and fed to one decoder, as the recorder
feeds a device's reads; the decoded messages and the bytes themselves
(``/raw/<device>``) are written with :class:`schemas.dataset.DatasetWriter`.

A file has no receive time. A decoder class may name the options its
protocol needs for files (``import_options``, e.g. PD0's ``{"time": "rtc"}``:
ensembles timed by their own clock); the caller's options override them.
Each raw block is logged at the earliest time decoded from it (a block
before the first decoded time waits for it), and every channel's log time
is kept monotonic, so a reader in log-time order rebuilds the bytes in file
order. Bad bytes are counted by the decoder, never raised: the counts come
back in :class:`ImportResult` and go into the ``seatrial.import`` metadata,
with what the decoder's ``import_notes()`` has to say (PD0: how far the
ensembles' times are from their GPS fixes, ``gps_minus_ensemble_time_s``).
"""

from __future__ import annotations

import os
import pathlib
from dataclasses import dataclass, field
from typing import Any

from recorder.errors import RecorderError
from recorder.protocols import COUNT_KEYS, Context, get
from schemas.dataset import DatasetWriter
from schemas.messages import RawBytes

BLOCK_BYTES = 4096


class ImportFileError(RecorderError):
    """A file cannot be imported (``str()`` is ``<file>: <what is wrong>``; the CLI prints ``seatrial: `` before it)."""

    def __init__(self, path, message: str):
        self.path = str(path)
        super().__init__(f"{path}: {message}")


@dataclass
class ImportResult:
    """What an import wrote: messages per topic, the decoder's counts, raw bytes, files."""

    messages: dict[str, int] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    raw_bytes: int = 0
    files: list[str] = field(default_factory=list)
    undecoded_tail_bytes: int = 0
    notes: dict[str, Any] = field(default_factory=dict)


def import_files(protocol: str, paths, output: str | os.PathLike, options: dict[str, Any] | None = None, *,
                 device: str | None = None, block_bytes: int = BLOCK_BYTES) -> ImportResult:
    """Decode ``paths`` (in order, one device's log) with ``protocol`` and write ``output`` (MCAP).

    Parameters
    ----------
    protocol : a registered protocol name (``recorder.protocols.names()``)
    paths : files, read in the order given as one continuous stream
    output : the dataset to write (replaced if it exists: the caller checks)
    options : protocol options (override the decoder's ``import_options``)
    device : device name (frame_id, ``/raw/<device>``); default the protocol name
    block_bytes : bytes per read

    Raises ImportFileError when a file cannot be read; KeyError for an unknown protocol.
    """
    proto = get(protocol)
    paths = [pathlib.Path(p) for p in paths]
    for p in paths:
        if p.is_dir():
            raise ImportFileError(p, "is a directory")
        if not p.exists():
            raise ImportFileError(p, "no such file")
    opts = dict(getattr(proto.decoder, "import_options", {}) or {})
    opts.update(options or {})
    name = device or proto.name
    dec = proto.decoder(Context(device=name, options=opts))
    raw_topic = f"/raw/{name}"
    result = ImportResult(files=[str(p) for p in paths])
    last_log: dict[str, int] = {}
    held_raw: list[bytes] = []
    seq = 0
    t_now = 0  # the latest decoded time: the "receive time" handed to the decoder

    def log_time(topic: str, t: int) -> int:
        t = max(t, last_log.get(topic, t))
        last_log[topic] = t
        return t

    with DatasetWriter(output) as w:
        info = {"source": f"seatrial import {protocol}", "protocol": protocol, "files": [p.name for p in paths],
                "sensors": {name: {"protocol": protocol, "model": "", "rate_hz": 0.0, "transport": "file",
                                   "latency_s": 0.0}}}
        w.set_dataset_info(info)

        def write_raw(data: bytes, t: int) -> None:
            nonlocal seq
            w.write(raw_topic, RawBytes(time_ns=t, device=name, data=data, monotonic_ns=0, sequence=seq),
                    log_time(raw_topic, t), t)
            seq += 1
            result.raw_bytes += len(data)

        def emit(out: list, block: bytes | None) -> None:
            nonlocal t_now
            times = [m.time_ns for _, m in out if getattr(m, "time_ns", 0)]
            if times:
                t_now = max(t_now, max(times))
                t_raw = min(times) if not last_log.get(raw_topic) else max(min(times), last_log[raw_topic])
                for data in held_raw:
                    write_raw(data, t_raw)
                held_raw.clear()
                if block is not None:
                    write_raw(block, t_raw)
            elif block is not None:
                if raw_topic in last_log:
                    write_raw(block, last_log[raw_topic])
                else:
                    held_raw.append(block)
            for topic, message in out:
                t = getattr(message, "time_ns", 0) or t_now
                w.write(topic, message, log_time(topic, t), t)

        for p in paths:
            try:
                f = open(p, "rb")
            except OSError as exc:
                raise ImportFileError(p, exc.strerror or str(exc)) from None
            with f:
                while True:
                    try:
                        block = f.read(block_bytes)
                    except OSError as exc:
                        raise ImportFileError(p, exc.strerror or str(exc)) from None
                    if not block:
                        break
                    emit(dec.feed(block, t_now, t_now), block)
        emit(dec.flush(), None)
        for data in held_raw:  # nothing decodable at all: the bytes are kept, at time 0
            write_raw(data, 0)
        result.counts = {k: int(v) for k, v in dec.counts().items()}
        result.undecoded_tail_bytes = int(getattr(dec, "pending_bytes", 0))
        notes = getattr(dec, "import_notes", None)
        result.notes = dict(notes()) if notes is not None else {}
        w.add_metadata("seatrial.import", {"protocol": protocol, "files": result.files,
                                           **{k: result.counts.get(k, 0) for k in COUNT_KEYS},
                                           "undecoded_tail_bytes": result.undecoded_tail_bytes, **result.notes})
        result.messages = {k: v for k, v in w.counts.items() if k != raw_topic}
    return result


__all__ = ["BLOCK_BYTES", "ImportFileError", "ImportResult", "import_files"]

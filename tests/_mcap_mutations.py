"""Record-level surgery on MCAP bytes, for the damage tests and the mutation fuzzer.

A file is split into its top-level records (opcode, body); chunks into their
inner records. :func:`assemble` puts records back together and, unless told
not to, recomputes what a careful forger would: the DataEnd's data-section
CRC, the footer's summary start and CRC. :func:`rechunk` rebuilds a chunk
from inner records with a fresh uncompressed CRC. So a test can make damage
that no CRC catches, and check that the reader notices it by other means.
"""

from __future__ import annotations

import struct
import zlib

import zstandard
from mcap.opcode import Opcode

MAGIC = b"\x89MCAP0\r\n"


def split(data: bytes) -> list[list]:
    """[[opcode, body], ...] of the top-level records between the magics."""
    out, pos = [], len(MAGIC)
    end = len(data) - len(MAGIC)
    while pos < end:
        op, length = struct.unpack_from("<BQ", data, pos)
        out.append([op, data[pos + 9:pos + 9 + length]])
        pos += 9 + length
        if op == Opcode.FOOTER:
            break
    return out


def assemble(records, *, fix_crcs: bool = True) -> bytes:
    """Magic, records, magic; with fix_crcs the DataEnd and Footer CRCs (and summary start) recomputed."""
    out = bytearray(MAGIC)
    summary_start = 0
    for op, body in records:
        body = bytes(body)
        if fix_crcs and op == Opcode.DATA_END:
            body = struct.pack("<I", zlib.crc32(bytes(out)))
        if fix_crcs and op == Opcode.FOOTER:
            start = summary_start or 0
            prefix = struct.pack("<BQ", op, len(body)) + struct.pack("<QQ", start, struct.unpack_from("<Q", body, 8)[0])
            crc = zlib.crc32(prefix, zlib.crc32(bytes(out[start:]))) if start else 0
            body = prefix[9:] + struct.pack("<I", crc)
        if op == Opcode.DATA_END:
            summary_start = len(out) + 9 + len(body)
        out += struct.pack("<BQ", op, len(body)) + body
    return bytes(out) + MAGIC


def zero_crcs(records) -> list[list]:
    """The same records with every CRC field 0 ("not computed"): chunks, attachments, DataEnd, Footer."""
    out = []
    for op, body in records:
        b = bytearray(body)
        if op == Opcode.CHUNK:
            b[24:28] = bytes(4)
        elif op == Opcode.ATTACHMENT:
            b[-4:] = bytes(4)
        elif op == Opcode.DATA_END:
            b[0:4] = bytes(4)
        elif op == Opcode.FOOTER:
            b[16:20] = bytes(4)
        out.append([op, bytes(b)])
    return out


def chunk_inner(body: bytes) -> tuple[tuple[int, int], list[list]]:
    """((start, end) times, [[opcode, body], ...]) of a chunk record's body."""
    start, end, size, _crc = struct.unpack_from("<QQQI", body, 0)
    n = struct.unpack_from("<I", body, 28)[0]
    compression = body[32:32 + n].decode()
    clen = struct.unpack_from("<Q", body, 32 + n)[0]
    raw = body[40 + n:40 + n + clen]
    data = zstandard.ZstdDecompressor().decompress(raw, max_output_size=size) if compression == "zstd" else raw
    inner, pos = [], 0
    while pos < len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        inner.append([op, data[pos + 9:pos + 9 + length]])
        pos += 9 + length
    return (start, end), inner


def rechunk(times: tuple[int, int], inner, *, crc: bool = True) -> bytes:
    """A zstd chunk body from inner records, its uncompressed CRC recomputed (or 0)."""
    data = b"".join(struct.pack("<BQ", op, len(b)) + bytes(b) for op, b in inner)
    comp = zstandard.ZstdCompressor().compress(data)
    return (struct.pack("<QQQI", times[0], times[1], len(data), zlib.crc32(data) if crc else 0)
            + struct.pack("<I", 4) + b"zstd" + struct.pack("<Q", len(comp)) + comp)


def message_fields(body: bytes) -> list:
    """[channel_id, sequence, log_time, publish_time, data] of a message record's body."""
    return [*struct.unpack_from("<HIQQ", body, 0), body[22:]]


def message_body(channel_id: int, sequence: int, log_time: int, publish_time: int, data: bytes) -> bytes:
    return struct.pack("<HIQQ", channel_id, sequence, log_time, publish_time) + data


def channel_fields(body: bytes) -> tuple[int, int, str]:
    """(id, schema_id, topic) of a channel record's body."""
    cid, sid, n = struct.unpack_from("<HHI", body, 0)
    return cid, sid, body[8:8 + n].decode()


def schema_fields(body: bytes) -> tuple[int, str]:
    sid, n = struct.unpack_from("<HI", body, 0)
    return sid, body[6:6 + n].decode()


def with_schema_id(body: bytes, schema_id: int) -> bytes:
    return body[:2] + struct.pack("<H", schema_id) + body[4:]


def chunk_indices(records) -> list[int]:
    return [i for i, (op, _) in enumerate(records) if op == Opcode.CHUNK]


def map_chunks(records, fn) -> list[list]:
    """Apply fn(inner records) -> inner records to every chunk, recomputing each chunk's CRC."""
    out = []
    for op, body in records:
        if op == Opcode.CHUNK:
            times, inner = chunk_inner(body)
            body = rechunk(times, fn(inner))
        out.append([op, body])
    return out


def map_summary_channels(records, fn) -> list[list]:
    """Apply fn(channel body) -> body to the top-level (summary) channel records."""
    return [[op, fn(body) if op == Opcode.CHANNEL else body] for op, body in records]

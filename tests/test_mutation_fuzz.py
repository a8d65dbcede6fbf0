"""The mutation fuzzer (issue 14): a few hundred seeded variants of a small trial, each read by
``info``, ``replay`` (both methods) and ``export``.

Every variant must end, for every command, in success or one expected error
(the CLI's own one-line kind), within a time limit, with the process's peak
memory (VmHWM) bounded. Damage must never be silently accepted: a variant
that reads without a single warning must hold exactly the original's content
(messages, metadata, attachments), unless the mutation is a forgery that
recomputes every CRC and leaves a consistent file (then only the robustness
checks apply). A sample of variants goes through the real CLI in a child
process with an address-space cap.

Mutations: byte flips, truncations, opcode changes (with and without the
CRCs recomputed), duplicated, swapped and hidden chunks, duplicated
messages, CRCs zeroed with damage behind them, length fields, times beyond
int64, messages moved to an unknown channel, metadata and attachment damage.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import pathlib
import resource
import signal
import struct
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest
from mcap.opcode import Opcode

from schemas.dataset import DatasetReader, DatasetWarning
from seatrial.cli import _is_expected
from tests import _mcap_mutations as mm
from tests._dataset_samples import write_sample

ROOT = pathlib.Path(__file__).resolve().parent.parent
SEED = 20261215
VARIANTS = 300
SECONDS_PER_COMMAND = 10.0
#: growth of the test process's peak RSS the whole fuzz may cause
MAX_PEAK_GROWTH = 300 * 2**20

#: kinds whose damage is undetectable by construction (every CRC recomputed over a consistent file)
FORGERIES = {"payload-forged", "metadata-forged", "attachment-forged", "channel-moved"}


def _vm_hwm() -> int:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) * 1024 for line in f if line.startswith("VmHWM:"))


@contextlib.contextmanager
def _deadline(seconds: float, what: str):
    def fire(signum, frame):
        raise TimeoutError(f"{what}: still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


# --------------------------------------------------------------------------- mutations


def _mutate(kind: str, data: bytes, rng: np.random.Generator) -> bytes:
    recs = mm.split(data)
    chunks = mm.chunk_indices(recs)
    pick = lambda seq: seq[int(rng.integers(0, len(seq)))]  # noqa: E731
    if kind == "flip":
        b = bytearray(data)
        for j in rng.integers(0, len(b), int(rng.integers(1, 9))):
            b[int(j)] ^= int(rng.integers(1, 256))
        return bytes(b)
    if kind == "cut":
        return data[:int(rng.integers(0, len(data)))]
    if kind in ("opcode", "opcode-fixed"):
        i = int(rng.integers(0, len(recs)))
        recs[i][0] = int(rng.choice([0x00, 0x02, 0x05, 0x06, 0x07, 0x08, 0x09, 0x0A, 0x0C, 0x0F, 0x42, 0x80, 0xFF]))
        return mm.assemble(recs, fix_crcs=kind == "opcode-fixed")
    if kind == "dup-chunk":
        i = pick(chunks)
        recs.insert(int(rng.integers(i + 1, len(recs) - 2)) if rng.random() < 0.5 else i + 1, list(recs[i]))
        end = next(k for k, r in enumerate(recs) if r[0] == Opcode.DATA_END)
        recs = [r for k, r in enumerate(recs) if not (k > end and r[0] == Opcode.CHUNK)]  # keep them in the data section
        return mm.assemble(recs)
    if kind == "swap-chunks":
        a, b = sorted(rng.choice(chunks, 2, replace=False).tolist())
        recs[a], recs[b] = recs[b], recs[a]
        return mm.assemble(recs)
    if kind == "hide-chunk":
        recs[pick(chunks)][0] = 0x66 + int(rng.integers(0, 16))  # an unknown record: readers skip it
        return mm.assemble(recs)
    if kind == "dup-message":
        i = pick(chunks)
        times, inner = mm.chunk_inner(recs[i][1])
        msgs = [k for k, (op, _) in enumerate(inner) if op == Opcode.MESSAGE]
        k = pick(msgs)
        inner.insert(int(rng.integers(k + 1, len(inner) + 1)), list(inner[k]))
        recs[i][1] = mm.rechunk(times, inner)
        return mm.assemble(recs)
    if kind == "crc-zero":
        recs = mm.zero_crcs(recs)
        i = pick(chunks)
        times, inner = mm.chunk_inner(recs[i][1])
        msgs = [k for k, (op, _) in enumerate(inner) if op == Opcode.MESSAGE]
        k = pick(msgs)
        f = mm.message_fields(inner[k][1])
        body = bytearray(f[4])
        if body:
            body[int(rng.integers(0, len(body)))] ^= 0x10
        inner[k][1] = mm.message_body(*f[:4], bytes(body))
        recs[i][1] = mm.rechunk(times, inner, crc=False)
        return mm.assemble(recs, fix_crcs=False)
    if kind in ("length", "length-fixed"):
        i = int(rng.integers(0, len(recs)))
        delta = int(rng.choice([-9, -1, 1, 7, 1 << 20, 1 << 40, -(1 << 62)]))
        out = bytearray(mm.assemble(recs, fix_crcs=False))
        pos = len(mm.MAGIC) + sum(9 + len(r[1]) for r in recs[:i])
        length = struct.unpack_from("<Q", out, pos + 1)[0]
        struct.pack_into("<Q", out, pos + 1, (length + delta) % 2**64)
        return bytes(out)
    if kind == "time-overflow":
        i = pick(chunks)
        times, inner = mm.chunk_inner(recs[i][1])
        k = pick([k for k, (op, _) in enumerate(inner) if op == Opcode.MESSAGE])
        f = mm.message_fields(inner[k][1])
        f[2 + int(rng.integers(0, 2))] = 2**64 - 1 - int(rng.integers(0, 2**62))
        inner[k][1] = mm.message_body(*f)
        recs[i][1] = mm.rechunk(times, inner)
        return mm.assemble(recs)
    if kind in ("payload-forged", "channel-moved"):
        i = pick(chunks)
        times, inner = mm.chunk_inner(recs[i][1])
        k = pick([k for k, (op, _) in enumerate(inner) if op == Opcode.MESSAGE])
        f = mm.message_fields(inner[k][1])
        if kind == "channel-moved":
            f[0] = int(rng.integers(0, 40))
        elif f[4]:
            body = bytearray(f[4])
            body[int(rng.integers(0, len(body)))] ^= int(rng.integers(1, 256))
            f[4] = bytes(body)
        inner[k][1] = mm.message_body(*f)
        recs[i][1] = mm.rechunk(times, inner)
        return mm.assemble(recs)
    if kind in ("metadata", "metadata-forged", "attachment", "attachment-forged"):
        op = Opcode.METADATA if kind.startswith("metadata") else Opcode.ATTACHMENT
        i = next(k for k, r in enumerate(recs) if r[0] == op)
        body = bytearray(recs[i][1])
        if rng.random() < 0.3:  # a length inside the record
            at = int(rng.integers(0, max(1, len(body) - 4)))
            body[at:at + 4] = struct.pack("<I", int(rng.integers(0, 2**32)))
        else:
            body[int(rng.integers(0, len(body) - 4))] ^= int(rng.integers(1, 256))
        if kind == "attachment-forged":
            body[-4:] = struct.pack("<I", __import__("zlib").crc32(bytes(body[:-4])))
        recs[i][1] = bytes(body)
        return mm.assemble(recs, fix_crcs=kind.endswith("forged"))
    raise AssertionError(kind)


KINDS = ["flip", "cut", "opcode", "opcode-fixed", "dup-chunk", "swap-chunks", "hide-chunk", "dup-message", "crc-zero",
         "length", "length-fixed", "time-overflow", "payload-forged", "channel-moved", "metadata", "metadata-forged",
         "attachment", "attachment-forged"]


# --------------------------------------------------------------------------- the three commands, in process


def _content(path) -> tuple:
    """What a dataset holds, order-free: messages (topic, times, data digest), metadata, attachments."""
    r = DatasetReader(path)
    msgs = sorted((c.topic, m.log_time, m.publish_time, hashlib.sha1(m.data).digest()) for c, m in r.messages())
    meta = sorted((k, sorted(v.items())) for k, v in r.metadata().items())
    att = sorted((a.name, a.media_type, hashlib.sha1(a.data).digest()) for a in r.attachments())
    return msgs, meta, att


def _run_commands(path, out_dir, seconds: float | None = SECONDS_PER_COMMAND) -> dict[str, tuple[str, str]]:
    """command -> (outcome, detail): 'ok' or 'error' (expected, one line) or 'crash' (a traceback).

    ``seconds=None`` runs without a deadline: the warm-up, whose first replay may compile the
    methods for longer than a command may take (an alarm inside numba's compiler would leave
    them uncompiled, and every variant would compile again).
    """
    from nav.replay import replay
    from schemas.tabular import export_dataset
    from seatrial.commands.info import build_report

    results = {}
    said: list[str] = []
    for name, call in (("info", lambda: build_report(path)),
                       ("replay", lambda: replay(path, ["method1", "method2"])),
                       ("export", lambda: export_dataset(path, out_dir / "export"))):
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings(record=True) as caught, (
                    _deadline(seconds, name) if seconds else contextlib.nullcontext()):
                warnings.simplefilter("always")
                got = call()
            said += [str(w.message) for w in caught if issubclass(w.category, DatasetWarning)]
            if name == "info":
                said += got["warnings"]
            raw = [w for w in caught if issubclass(w.category, RuntimeWarning)]
            results[name] = ("ok", f"raw warning {raw[0].message}" if raw else "")
        except TimeoutError as exc:
            results[name] = ("crash", str(exc))
        except Exception as exc:  # noqa: BLE001 - classified below
            if _is_expected(exc) and "\n" not in str(exc).strip():
                results[name] = ("error", str(exc))
            else:
                results[name] = ("crash", f"{type(exc).__name__}: {exc}")
        results[name] += (time.perf_counter() - t0,)
    results["said"] = said
    return results


@pytest.fixture(scope="module")
def original(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz")
    p = d / "small.mcap"
    write_sample(p, seconds=3.0, seed=11, chunk_seconds=0.25)
    return p


def test_mutation_fuzz_in_process(original, tmp_path):
    data = original.read_bytes()
    base = _content(original)
    rng = np.random.default_rng(SEED)
    _run_commands(original, tmp_path / "warm", seconds=None)  # compile and import once, before the memory baseline
    hwm0 = _vm_hwm()
    tally: dict[str, dict[str, int]] = {}
    failures = []
    t_start = time.perf_counter()
    for i in range(VARIANTS):
        kind = KINDS[i % len(KINDS)]
        variant = _mutate(kind, data, rng)
        if variant == data:
            continue
        p = tmp_path / f"v{i:03d}.mcap"
        p.write_bytes(variant)
        res = _run_commands(p, tmp_path / f"o{i:03d}")
        said = res.pop("said")
        where = f"variant {i} ({kind})"
        for name, (outcome, detail, seconds) in res.items():
            if outcome == "crash":
                failures.append(f"{where}: {name}: {detail}")
            elif outcome == "ok" and detail:
                failures.append(f"{where}: {name}: {detail}")
        if res["info"][0] == "error":
            # the reader refused the file: replay and export, reading the same records, refuse it too
            for name in ("replay", "export"):
                if res[name][0] == "ok":
                    failures.append(f"{where}: info refused it ({res['info'][1]}) but {name} accepted it")
        elif not said and kind not in FORGERIES:
            try:
                content = _content(p)
            except Exception as exc:  # noqa: BLE001
                failures.append(f"{where}: info read it silently but the messages do not: {exc}")
            else:
                if content != base:
                    failures.append(f"{where}: damage silently accepted (content differs, nothing said)")
        hwm = _vm_hwm()
        if hwm - hwm0 > MAX_PEAK_GROWTH:
            failures.append(f"{where}: peak memory grew by {(hwm - hwm0) / 2**20:.0f} MiB")
            break
        outcome = "read" if res["info"][0] == "ok" and not said else ("said" if res["info"][0] == "ok" else "refused")
        tally.setdefault(kind, {}).setdefault(outcome, 0)
        tally[kind][outcome] += 1
        for f in (tmp_path / f"o{i:03d}").rglob("*"):
            if f.is_file():
                f.unlink()
        p.unlink()
    elapsed = time.perf_counter() - t_start
    print(f"\nfuzz: {sum(sum(v.values()) for v in tally.values())} variants in {elapsed:.1f} s, "
          f"peak growth {(_vm_hwm() - hwm0) / 2**20:.0f} MiB")
    for kind in KINDS:
        print(f"  {kind:18s} {tally.get(kind, {})}")
    assert not failures, "\n".join(failures[:30])
    # the fuzzer exercises what it claims: damage refused, damage said, consistent files read
    refused = sum(v.get("refused", 0) for v in tally.values())
    said_n = sum(v.get("said", 0) for v in tally.values())
    assert refused > 100 and said_n > 20, tally
    for kind in ("flip", "cut", "opcode", "length", "metadata", "attachment", "time-overflow"):
        assert set(tally[kind]) == {"refused"}, (kind, tally[kind])
    for kind in ("dup-chunk", "swap-chunks", "hide-chunk", "dup-message", "crc-zero"):
        assert "read" not in tally[kind], (kind, tally[kind])


# --------------------------------------------------------------------------- a sample through the CLI, capped

_PEAK_WRAPPER = """
import os, sys
from seatrial.cli import main
rc = main(sys.argv[1:])
with open('/proc/self/status') as f:
    hwm_kb = next(int(line.split()[1]) for line in f if line.startswith('VmHWM:'))
with open(os.environ['SEATRIAL_TEST_PEAK_FILE'], 'w') as f:
    f.write(str(hwm_kb * 1024))
sys.stdout.flush(); sys.stderr.flush()
os._exit(rc)
"""
CAP = 1536 * 2**20


def _capped():
    resource.setrlimit(resource.RLIMIT_AS, (CAP, CAP))


def test_mutation_fuzz_sample_through_the_cli(original, tmp_path):
    data = original.read_bytes()
    rng = np.random.default_rng(SEED + 1)
    env = {k: v for k, v in os.environ.items() if k != "SEATRIAL_DEBUG"}
    env["PYTHONPATH"] = str(ROOT)
    cases = [("flip", ["info"]), ("cut", ["export", "-o", "{out}"]), ("length", ["info", "--json"]),
             ("dup-chunk", ["info"]), ("crc-zero", ["export", "-o", "{out}"]), ("opcode", ["replay", "--method", "1"]),
             ("hide-chunk", ["replay", "--method", "1", "--json"])]
    for n, (kind, command) in enumerate(cases):
        p = tmp_path / f"c{n}.mcap"
        variant = data
        while variant == data:  # a mutation may change nothing (a copy that landed outside the data section)
            variant = _mutate(kind, data, rng)
        p.write_bytes(variant)
        out = tmp_path / f"out{n}"
        argv = [command[0], str(p), *[a.replace("{out}", str(out)) for a in command[1:]]]
        env["SEATRIAL_TEST_PEAK_FILE"] = str(tmp_path / f"peak{n}")
        proc = subprocess.run([sys.executable, "-c", _PEAK_WRAPPER, *argv], capture_output=True, text=True, cwd=ROOT,
                              env=env, timeout=60, preexec_fn=_capped)
        peak = int((tmp_path / f"peak{n}").read_text())
        err = proc.stderr
        assert "Traceback" not in err and "internal error" not in err, (kind, err)
        assert peak < 300 * 2**20, (kind, peak)
        lines = [line for line in err.splitlines() if line.startswith("seatrial: ") and "warning" not in line]
        if proc.returncode:
            assert proc.returncode == 1 and len(lines) == 1 and lines[0].startswith(f"seatrial: {p}: "), (kind, err)
        else:  # read: the damage was said
            assert f"seatrial: warning: {p}: " in err or "warning: " in proc.stdout, (kind, err, proc.stdout[:500])

"""An independent reader agrees with ours: the TypeScript MCAP library.

Installs the npm packages @mcap/core and @mcap/support into a temporary
folder (once per test session) and reads datasets we wrote with
McapIndexedReader, zstd chunks decompressed by @mcap/support's handlers. The
channels, schemas, message counts (counted by reading every message, CRCs
checked) and the bytes of the messages must equal ours. Nothing is skipped:
without npm or the registry the test fails and says why.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess

import pytest

from schemas.dataset import DatasetReader
from tests._dataset_samples import write_sample

PACKAGES = ["@mcap/core@2", "@mcap/support@1"]

NODE_SCRIPT = r"""
const { McapIndexedReader } = require("@mcap/core");
const { loadDecompressHandlers } = require("@mcap/support");
const fs = require("fs/promises");
const crypto = require("crypto");

class FileReadable {
  constructor(fh) { this.fh = fh; }
  async size() { return BigInt((await this.fh.stat()).size); }
  async read(offset, size) {
    const buf = Buffer.alloc(Number(size));
    const { bytesRead } = await this.fh.read(buf, 0, Number(size), Number(offset));
    if (bytesRead !== Number(size)) throw new Error(`short read at ${offset}`);
    return new Uint8Array(buf.buffer, buf.byteOffset, buf.byteLength);
  }
}

async function describe(path, decompressHandlers) {
  const fh = await fs.open(path, "r");
  try {
    const reader = await McapIndexedReader.Initialize({ readable: new FileReadable(fh), decompressHandlers });
    const counts = {}, digests = {};
    for await (const msg of reader.readMessages({ validateCrcs: true })) {
      const topic = reader.channelsById.get(msg.channelId).topic;
      counts[topic] = (counts[topic] || 0) + 1;
      const h = digests[topic] || (digests[topic] = crypto.createHash("sha256"));
      h.update(msg.logTime.toString() + ":");
      h.update(msg.data);
    }
    const channels = {};
    for (const ch of reader.channelsById.values()) {
      const schema = reader.schemasById.get(ch.schemaId);
      channels[ch.topic] = {
        schema: schema ? schema.name : "", encoding: ch.messageEncoding, count: counts[ch.topic] || 0,
        sha256: digests[ch.topic] ? digests[ch.topic].digest("hex") : null,
      };
    }
    const statistics = {};
    if (reader.statistics) {
      for (const [id, n] of reader.statistics.channelMessageCounts) statistics[reader.channelsById.get(id).topic] = Number(n);
    }
    return {
      channels, statistics, chunks: reader.chunkIndexes.length,
      compression: [...new Set(reader.chunkIndexes.map((c) => c.compression))],
      metadata: reader.metadataIndexes.map((m) => m.name), attachments: reader.attachmentIndexes.map((a) => a.name),
    };
  } finally {
    await fh.close();
  }
}

(async () => {
  const decompressHandlers = await loadDecompressHandlers();
  const out = {};
  for (const path of process.argv.slice(2)) out[path] = await describe(path, decompressHandlers);
  process.stdout.write(JSON.stringify(out));
})().catch((e) => { console.error(String((e && e.stack) || e)); process.exit(1); });
"""


@pytest.fixture(scope="session")
def mcap_node(tmp_path_factory):
    """A folder with @mcap/core and @mcap/support installed, and the reader script in it."""
    npm, node = shutil.which("npm"), shutil.which("node")
    if not npm or not node:
        pytest.fail("the independent-reader test needs Node.js and npm on PATH (apt-get install nodejs npm)")
    folder = tmp_path_factory.mktemp("mcap-node")
    (folder / "package.json").write_text('{"name": "seatrial-mcap-check", "private": true}\n')
    try:
        proc = subprocess.run([npm, "install", "--no-audit", "--no-fund", "--loglevel=error", *PACKAGES],
                              cwd=folder, capture_output=True, text=True, timeout=180)
    except subprocess.TimeoutExpired:
        pytest.fail(f"npm install {' '.join(PACKAGES)} did not finish in 180 s (is the npm registry reachable?)")
    if proc.returncode != 0:
        pytest.fail(f"npm install {' '.join(PACKAGES)} failed ({proc.returncode}): {proc.stderr.strip()[-800:]}")
    (folder / "read.cjs").write_text(NODE_SCRIPT)
    return node, folder


def _read_with_node(mcap_node, *paths):
    node, folder = mcap_node
    proc = subprocess.run([node, str(folder / "read.cjs"), *map(str, paths)], cwd=folder,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, f"@mcap/core could not read the file: {proc.stderr.strip()[-1500:]}"
    return json.loads(proc.stdout)


def _ours(path):
    r = DatasetReader(path)
    digests: dict[str, object] = {}
    counts: dict[str, int] = {}
    for channel, msg in r.messages():
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        h = digests.setdefault(channel.topic, hashlib.sha256())
        h.update(f"{msg.log_time}:".encode())
        h.update(msg.data)
    schemas = {c.topic: r.schemas[c.schema_id].name for c in r.channels.values()}
    return {t: {"schema": schemas[t], "count": counts.get(t, 0), "sha256": digests[t].hexdigest() if t in digests else None}
            for t in schemas}


def test_node_mcap_reader_reads_a_simulated_trial(sim_trial, mcap_node):
    trial = sim_trial("tokyo-bay-clean", seed=1, duration_s=60.0)
    theirs = _read_with_node(mcap_node, trial)[str(trial)]
    ours = _ours(trial)
    assert {k: {"schema": v["schema"], "count": v["count"], "sha256": v["sha256"]} for k, v in theirs["channels"].items()} == ours
    assert ours["/imu"]["count"] == 6000 and theirs["compression"] == ["zstd"]


def test_node_mcap_reader_sees_what_we_wrote(tmp_path, mcap_node):
    sample = tmp_path / "sample.mcap"
    counts = write_sample(sample, seconds=6.0, seed=2)
    # a second file, written through the CSV import path
    from schemas.tabular import export_dataset, import_tables

    export_dataset(sample, tmp_path / "csv", "csv")
    imported = tmp_path / "imported.mcap"
    import_tables(tmp_path / "csv", imported, "csv")

    theirs = _read_with_node(mcap_node, sample, imported)
    for path in (sample, imported):
        t = theirs[str(path)]
        ours = _ours(path)
        assert {k: {"schema": v["schema"], "count": v["count"], "sha256": v["sha256"]} for k, v in t["channels"].items()} == ours
        assert t["statistics"] == {k: v["count"] for k, v in ours.items()}
        assert t["compression"] == ["zstd"] and t["chunks"] >= 6
        assert t["metadata"] == ["seatrial.dataset"] and t["attachments"] == ["config.toml"]
    assert {k: v["count"] for k, v in theirs[str(sample)]["channels"].items()} == counts
    assert theirs[str(sample)]["channels"]["/gnss/location"]["schema"] == "foxglove.LocationFix"

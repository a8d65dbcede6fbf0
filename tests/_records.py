"""A dataset's data-section records as plain tuples, to compare two files record by record."""

from __future__ import annotations

from mcap.records import Attachment, Channel, DataEnd, Header, Message, Metadata, Schema

from schemas.dataset import DatasetReader


def snapshot(path) -> dict:
    """header, schemas, channels, messages (per topic and in file order as ``order``), attachments, metadata.

    header, schemas and channels by id, messages per topic in file order, attachments, metadata."""
    out = {"header": None, "schemas": {}, "channels": {}, "messages": {}, "attachments": [], "metadata": [], "order": []}
    topics = {}
    for r in DatasetReader(path).records():
        if isinstance(r, DataEnd):
            break
        if isinstance(r, Header):
            out["header"] = (r.profile, r.library)
        elif isinstance(r, Schema):
            out["schemas"].setdefault(r.id, (r.name, r.encoding, bytes(r.data)))
        elif isinstance(r, Channel):
            out["channels"].setdefault(r.id, (r.topic, r.message_encoding, r.schema_id, dict(r.metadata)))
            topics[r.id] = r.topic
        elif isinstance(r, Message):
            m = (r.channel_id, r.sequence, r.log_time, r.publish_time, bytes(r.data))
            out["messages"].setdefault(topics[r.channel_id], []).append(m)
            out["order"].append((topics[r.channel_id], m))
        elif isinstance(r, Attachment):
            out["attachments"].append((r.name, r.media_type, r.create_time, r.log_time, bytes(r.data)))
        elif isinstance(r, Metadata):
            out["metadata"].append((r.name, dict(r.metadata)))
    return out

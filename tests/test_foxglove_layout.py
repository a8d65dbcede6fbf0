"""The Foxglove layout in the repository names topics and fields the data contract has."""

from __future__ import annotations

import json
import pathlib

from schemas import annotations as A
from schemas.messages import TOPICS, LocationFix

LAYOUT = pathlib.Path(__file__).resolve().parent.parent / "viz" / "foxglove" / "seatrial-layout.json"


def _panels(node):
    if isinstance(node, str):
        yield node
    else:
        yield from _panels(node["first"])
        yield from _panels(node["second"])


def test_layout_panels_and_paths_exist():
    layout = json.loads(LAYOUT.read_text(encoding="utf-8"))
    panels = set(_panels(layout["layout"]))
    assert panels == set(layout["configById"])
    topics = dict(TOPICS)
    assert layout["configById"]["map!seatrial"]["followTopic"] == "/gnss/location" and topics["/gnss/location"] is LocationFix
    assert layout["configById"]["RosOut!annotations"]["topicToRender"] == A.LOG_TOPIC
    assert layout["configById"]["RawMessages!annotations"]["topicPath"] == A.TOPIC
    paths = [p["value"] for k, c in layout["configById"].items() if k.startswith("Plot!") for p in c["paths"]]
    assert len(paths) == 7
    for path in paths:
        topic = next(t for t in sorted(topics, key=len, reverse=True) if path.startswith(t + "."))
        desc = topics[topic].DESCRIPTOR
        for name in path[len(topic) + 1:].split("."):
            field = desc.fields_by_name[name]  # KeyError: the layout names a field the contract lacks
            desc = field.message_type

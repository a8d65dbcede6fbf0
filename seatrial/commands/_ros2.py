"""The ``ros2`` branches of ``seatrial export`` and ``seatrial import`` (kept here, beside them, so they stay small)."""

from __future__ import annotations

import pathlib
import sys


def export_ros2(dataset, out: pathlib.Path, force: bool) -> int:
    from schemas.ros2 import Ros2Error, export_bag

    if out.exists():
        if not force:
            raise Ros2Error(out, "exists (use --force to replace it)")
        if out.is_dir():
            raise Ros2Error(out, "is a folder: remove it first")
        out.unlink()
    result = export_bag(dataset, out)
    counts, left = result["counts"], result["left_out"]
    print(f"wrote {sum(counts.values())} messages on {len(counts)} ROS 2 topics to {out}", file=sys.stderr)
    if left:
        print("left out (no standard ROS 2 message): " + ", ".join(f"{t} ({n})" for t, n in sorted(left.items())),
              file=sys.stderr)
    return 0


def import_ros2(bag, out: pathlib.Path, topic_args: list[str]) -> int:
    from schemas.ros2 import Ros2Error, import_bag

    topics = {}
    for item in topic_args:
        ros_topic, sep, ours = item.partition("=")
        if not sep or not ros_topic.strip():
            raise Ros2Error(None, f"--topic {item!r}: give ROS_TOPIC=STREAM (e.g. /ins/imu=/imu)")
        topics[ros_topic.strip()] = ours.strip()
    counts = import_bag(bag, out, topics)
    n = len(counts)
    print(f"wrote {sum(counts.values())} messages on {n} channel{'' if n == 1 else 's'} to {out}", file=sys.stderr)
    return 0

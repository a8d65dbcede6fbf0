"""The message types of the data contract, by schema name and by topic.

``TOPICS`` is DESIGN.md's channel table: the message type each standard topic
carries. ``/raw/<device>`` and ``/nav/<method>/...`` are families, matched by
prefix in :func:`message_type_for_topic`.
"""

from __future__ import annotations

from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix

from schemas import recorder_pb2, sensors_pb2, truth_pb2
from schemas.common_pb2 import Quaternion, Vector3
from schemas.recorder_pb2 import Annotation, ClockModel, Diagnostics, DeviceStatus, RawBytes
from schemas.sensors_pb2 import Attitude, Depth, Dvl, DvlPosition, FixQuality, GnssFix, GnssVelocity, Heading, Imu
from schemas.truth_pb2 import (
    AttitudeErrorState,
    DvlErrorState,
    GnssErrorState,
    HeadingErrorState,
    ImuErrorState,
    NavSolution,
    TruthPose,
)

SCHEMA_VERSION = 1

#: every message class of the contract, by its full protobuf name
MESSAGE_TYPES = {
    cls.DESCRIPTOR.full_name: cls
    for module in (sensors_pb2, recorder_pb2, truth_pb2)
    for cls in (getattr(module, name) for name in module.DESCRIPTOR.message_types_by_name)
}
MESSAGE_TYPES[LocationFix.DESCRIPTOR.full_name] = LocationFix

#: the standard topics and the message each carries
TOPICS = {
    "/imu": Imu,
    "/dvl": Dvl,
    "/dvl/position": DvlPosition,
    "/gnss/fix": GnssFix,
    "/gnss/location": LocationFix,
    "/gnss/velocity": GnssVelocity,
    "/heading": Heading,
    "/attitude/reference": Attitude,
    "/depth": Depth,
    "/recorder/diagnostics": Diagnostics,
    "/recorder/clock": ClockModel,
    "/annotations": Annotation,
    "/truth/pose": TruthPose,
    "/truth/imu_error": ImuErrorState,
    "/truth/dvl_error": DvlErrorState,
    "/truth/heading_error": HeadingErrorState,
    "/truth/attitude_error": AttitudeErrorState,
    "/truth/gnss_error": GnssErrorState,
}

#: annotation label that marks the start of the GNSS outage of a trial
OUTAGE_START_LABEL = "gnss-outage-start"


def message_type_for_topic(topic: str):
    """The message class a topic carries under the contract, or None."""
    if topic in TOPICS:
        return TOPICS[topic]
    if topic.startswith("/raw/"):
        return RawBytes
    if topic.startswith("/nav/"):
        return NavSolution
    return None


__all__ = [
    "Annotation", "Attitude", "AttitudeErrorState", "ClockModel", "Depth", "DeviceStatus",
    "Diagnostics", "Dvl", "DvlErrorState", "DvlPosition", "FixQuality", "GnssErrorState", "GnssFix",
    "GnssVelocity", "Heading", "HeadingErrorState", "Imu", "ImuErrorState", "LocationFix",
    "MESSAGE_TYPES", "NavSolution", "OUTAGE_START_LABEL", "Quaternion", "RawBytes",
    "SCHEMA_VERSION", "TOPICS", "TruthPose", "Vector3", "message_type_for_topic",
]

"""Device protocols: one file each, found through one registry.

A protocol is a *decoder* (bytes in, contract messages out, no I/O) with, in
the same file, the *encoder* the simulator uses to speak it. The recorder's
:class:`recorder.processor.Processor`, ``seatrial reparse`` and every
``seatrial import <protocol>`` of a vendor's log file find decoders here, by
the name a trial config gives as a device's ``protocol``.

The decoder interface
---------------------
``Decoder(context)`` builds one device's decoder from a :class:`Context`.

``feed(data, mono_ns, t_rx_ns, source="") -> list[(topic, message)]``
    One read of the device (any number of bytes, frames cut anywhere; a
    datagram's bytes with its sender ``source``). Returns the contract
    messages (``schemas.messages``) it completes, in order. ``mono_ns`` is the
    host's monotonic receive time, ``t_rx_ns`` the same moment in UTC through
    the clock model. Never raises on bad device bytes: they are counted.
``has_pending() -> bool`` / ``flush() -> list[(topic, message)]``
    A message held for a partner (GGA waiting for its GST) goes out on
    ``flush``, when the device goes quiet or at the end.
``counts() -> dict[str, int]``
    At least the keys of :data:`COUNT_KEYS`: ``checksum_errors``,
    ``parse_errors``, ``unknown`` (well-formed frames of a kind not decoded),
    ``garbage_bytes`` (bytes outside any frame), ``dropped`` (frames the
    device sent that never arrived, from its counter), ``messages``.

A decoder that reads GNSS time calls ``context.observe_time(mono_ns, utc_ns,
source)`` so the clock model can be fitted from it (only the trial's clock
device is given one).

Registering
-----------
At the bottom of the protocol's file::

    register(Protocol("pd0", Pd0Decoder, "Teledyne RDI PD0 binary ensembles",
                      import_name="pd0", time_source=False))

and its module name in :data:`_MODULES` below (imported lazily on first use, so
that the recorder does not import every vendor's parser at start-up). That is
all: the config's ``protocol`` check, :class:`recorder.processor.Processor`,
``seatrial reparse``, ``seatrial import <import_name>`` and the diagnostics'
counters find it here. A decoder publishing topics beyond
:data:`STANDARD_TOPICS` names them in ``Protocol.topics`` (``reparse``
regenerates those). ``raw`` is the protocol without a decoder (bytes kept in
``/raw/<device>`` only). Binary protocols with a sync word and a length field
can build on :class:`recorder.protocols.framed.FramedDecoder`.

Registered here: ``nmea`` (nmea.py), ``imu-frame`` (imu_frame.py), ``ubx``
(ubx.py, pyubx2), ``sbf`` (sbf.py, pysbf2), ``raw``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

#: the counters every decoder's ``counts()`` has (``recorder/diagnostics`` reports them)
COUNT_KEYS = ("checksum_errors", "parse_errors", "unknown", "garbage_bytes", "dropped", "messages")

#: modules that register a protocol, imported on the first lookup
_MODULES: list[str] = ["nmea", "imu_frame", "ubx", "sbf", "pd0", "pd6", "waterlinked", "xsens"]

#: the standard topics a decoder may publish (under the device's topic prefix); ``reparse``
#: regenerates them. A protocol publishing others names them in ``Protocol.topics``.
STANDARD_TOPICS = ("/gnss/fix", "/gnss/location", "/gnss/velocity", "/heading", "/attitude/reference",
                   "/dvl", "/dvl/water", "/depth", "/imu")


@dataclass(frozen=True)
class Context:
    """What a decoder knows of its device (from the trial config, or an importer's options).

    Attributes
    ----------
    device : str, the device name (the ``frame_id`` of its messages)
    latency_ns : int, ns, receive time minus time of validity for data that carries no time
    rate_hz : float, Hz, nominal output rate (0 unknown), for counter-based timing
    topic_prefix : str, prepended to the standard topics ("" gives ``/dvl``, ``/imu`` ...)
    observe_time : callable(mono_ns, utc_ns, source) or None, receives GNSS time observations
    options : dict, protocol options from the config's ``[device.protocol_options]`` table
    """

    device: str
    latency_ns: int = 0
    rate_hz: float = 0.0
    topic_prefix: str = ""
    observe_time: Callable[[int, int, str], None] | None = None
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Protocol:
    """A registered protocol.

    Attributes
    ----------
    name : the config's ``protocol`` value, e.g. ``"nmea"``, ``"pd0"``
    decoder : the decoder class, called with a :class:`Context`; None: bytes kept raw only
    description : one line for ``--help`` and error messages
    import_name : the ``seatrial import <name>`` of its log files, or "" if none
    time_source : True when its decoder can feed the clock model (GNSS time)
    topics : topics it publishes beyond :data:`STANDARD_TOPICS` (``reparse`` regenerates them)
    """

    name: str
    decoder: Callable[[Context], Any] | None
    description: str
    import_name: str = ""
    time_source: bool = False
    topics: tuple[str, ...] = ()


class Decoder:
    """What most decoders share: nothing held back for a partner, and counters in ``self._counts``.

    A subclass sets ``self._counts = dict.fromkeys(COUNT_KEYS, 0)`` (plus keys of
    its own) and overrides ``has_pending``/``flush`` only when it holds messages back.
    """

    _counts: dict[str, int]

    def has_pending(self) -> bool:
        return False

    def flush(self) -> list:
        return []

    def counts(self) -> dict[str, int]:
        return dict(self._counts)


_REGISTRY: dict[str, Protocol] = {}
_loaded = False


def register(protocol: Protocol) -> Protocol:
    """Add a protocol (at import of its module). A second one of the same name is a bug."""
    if protocol.name in _REGISTRY and _REGISTRY[protocol.name] is not protocol:
        raise ValueError(f"protocol {protocol.name!r} registered twice")
    _REGISTRY[protocol.name] = protocol
    return protocol


def _load() -> None:
    global _loaded
    if not _loaded:
        for module in _MODULES:
            importlib.import_module(f"recorder.protocols.{module}")
        _loaded = True


def get(name: str) -> Protocol:
    """The protocol of that name; KeyError names the known ones."""
    _load()
    try:
        return _REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown protocol {name!r} (known: {', '.join(names())})") from None


def names() -> list[str]:
    """Every registered protocol's name, sorted."""
    _load()
    return sorted(_REGISTRY)


def decoder(name: str, context: Context):
    """A new decoder for one device; None for a protocol whose bytes are only kept raw."""
    factory = get(name).decoder
    return None if factory is None else factory(context)


def importable() -> dict[str, Protocol]:
    """``seatrial import`` name -> protocol, for every protocol with an ``import_name``."""
    _load()
    return {p.import_name: p for p in _REGISTRY.values() if p.import_name}


register(Protocol("raw", None, "bytes kept in /raw/<device> only, not decoded"))

__all__ = ["COUNT_KEYS", "STANDARD_TOPICS", "Context", "Protocol", "decoder", "get", "importable", "names",
           "register"]

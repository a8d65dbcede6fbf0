"""The trace: every intermediate of a navigation run, as arrays, for viz.

A method returns a :class:`Trace`; ``nav.evaluate`` adds errors against the
reference to it; viz draws it (and never computes). A trace is a flat mapping
of *series* names (slash-separated, e.g. ``direction_kf/bias``) to
:class:`Series` (int64 ns times, values, unit, component labels), plus a list
of :class:`Event` (outage start, DZUPT updates, gating rejections ...).

Standard series names that viz gives a special place (all optional):

``solution/lat_rad``, ``solution/lon_rad``
    the navigated track (map), rad
``solution/heading_rad``, ``solution/roll_rad``, ``solution/pitch_rad``
    attitude (3D view, heading and attitude plots), rad
``solution/speed_mps``
    speed over ground, m/s
``error/horizontal_m``, ``error/north_m``, ``error/east_m``
    position error against the reference, m
``error/heading_rad``
    heading error against the reference, rad

Everything else is drawn as a time series under the method's tab, grouped by
the first part of its name. Angles are stored in radians; a series whose unit
is ``rad`` or ``rad/s`` is shown in degrees by viz.

Each series says what it is (:data:`ROLES`), and viz draws it by that, never
by its name: an ``estimate`` as a line; its ``sd`` (``of`` = the estimate's
name) as a +/-3 sd band around it; a ``truth`` (``of`` = the estimate) as a
reference line beside it; a ``marker`` as points (rejected epochs, DZUPT
updates); an ``error`` (estimate minus reference) as a line, with its ``sd``
envelope when one names it; a ``statistic`` (NIS, NEES) as points, with its
chi-square ``bounds`` as lines.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

#: what a series is, for viz (see the module docstring)
ROLES = ("estimate", "sd", "truth", "marker", "error", "statistic")


@dataclass
class Series:
    """One time series.

    Attributes
    ----------
    t_ns : (N,) int64, ns since the Unix epoch (UTC)
    values : (N,) or (N, K) float
    unit : str, e.g. "m", "rad", "rad/s", "m/s"
    labels : component names for (N, K) values, e.g. ("north", "east")
    role : one of ROLES: what the series is, for viz
    of : for an ``sd`` or ``truth``, the name of the series it belongs to
    bounds : for a ``statistic``, (lower, upper) consistency bounds (e.g. chi-square 2.5 %/97.5 %)
    """

    t_ns: np.ndarray
    values: np.ndarray
    unit: str = ""
    labels: tuple[str, ...] | None = None
    role: str = "estimate"
    of: str | None = None
    bounds: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        self.t_ns = np.asarray(self.t_ns, dtype=np.int64)
        self.values = np.asarray(self.values)
        if self.values.shape[0] != self.t_ns.shape[0]:
            raise ValueError(f"series has {self.t_ns.shape[0]} times but {self.values.shape[0]} values")
        if self.labels is not None and (self.values.ndim != 2 or self.values.shape[1] != len(self.labels)):
            raise ValueError("labels must name each column of a 2-D series")
        if self.role not in ROLES:
            raise ValueError(f"role {self.role!r} is not one of {', '.join(ROLES)}")
        if self.of is not None and self.role not in ("sd", "truth"):
            raise ValueError(f"only an sd or truth series belongs to another ('of'), not a {self.role}")


@dataclass
class Event:
    """A moment worth a line in the event log.

    kind : short machine name, e.g. "outage-start", "dzupt", "dvl-rejected",
        "bottom-lock-lost", "temperature"
    level : "info", "warning" or "error"
    """

    t_ns: int
    kind: str
    text: str
    level: str = "info"


@dataclass
class Trace:
    """Everything one method computed over one trial."""

    method: str
    series: dict[str, Series] = field(default_factory=dict)
    events: list[Event] = field(default_factory=list)
    #: scalar results (JSON-able), e.g. runtime_s, filled by the method and evaluate
    summary: dict[str, float | int | str | None] = field(default_factory=dict)

    def add(self, name: str, t_ns, values, unit: str = "", labels: Sequence[str] | None = None, *,
            role: str = "estimate", of: str | None = None, bounds: tuple[float, float] | None = None) -> Series:
        s = Series(t_ns, values, unit, None if labels is None else tuple(labels), role, of,
                   None if bounds is None else (float(bounds[0]), float(bounds[1])))
        self.series[name] = s
        return s

    def event(self, t_ns: int, kind: str, text: str, level: str = "info") -> None:
        self.events.append(Event(int(t_ns), kind, text, level))

    def __contains__(self, name: str) -> bool:
        return name in self.series

    def __getitem__(self, name: str) -> Series:
        return self.series[name]

    def groups(self) -> Iterator[tuple[str, list[str]]]:
        """(group, names) with group = first part of each series name, in insertion order."""
        seen: dict[str, list[str]] = {}
        for name in self.series:
            seen.setdefault(name.split("/", 1)[0], []).append(name)
        yield from seen.items()

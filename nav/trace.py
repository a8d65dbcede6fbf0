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
``baseline/lat_rad``, ``baseline/lon_rad``
    the simplest navigation of the same data (Method 1: gyro heading and DVL
    velocity integrated, no ship model), drawn dim on the map; ``nav.evaluate``
    gives its errors as ``baseline_*_horizontal_error_m``

Everything else is drawn as a time series under the method's tab, grouped by
the first part of its name. Angles are stored in radians; a series whose unit
is ``rad`` or ``rad/s`` is shown in degrees by viz.

Each series says what it is (:data:`ROLES`), and viz draws it by that, never
by its name (renaming a series does not change how it is drawn):

``estimate``
    a line (the default: a series that says nothing is a plain estimate).
    With ``of`` naming another estimate, it is another view of that quantity
    (e.g. the bias each DZUPT window set, of the bias the heading integration
    uses) and is drawn on that estimate's plot as well as on its own.
``sd``
    ``of`` = the estimate it is the standard deviation of (same times; the
    same shape, or one column per name when ``of`` is a tuple of 1-D series):
    a +/-3 sd band around it, not a series of its own. Without ``of``, a line.
``truth``
    ``of`` = the estimate it is the reference for: a reference line on its plot.
``marker``
    points (rejected epochs, flags); with ``of``, on that series' plot (and, for
    boolean flags, at its values).
``error``
    estimate minus reference: a line, with its ``sd`` band when one names it.
``statistic``
    NIS, NEES: points, with ``bounds`` (e.g. chi-square 2.5 %/97.5 %) as lines.

``panel`` (optional) names the plot of its group a series goes on, when it
must not share the group's plot of its unit (a bias beside the rate it
corrects: ``panel="bias"``); viz's report draws the ``bias`` panels as its bias
figure.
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
    of : the name of the series it belongs to (see the module docstring); for an ``sd`` table,
        a tuple of names, one per column
    bounds : for a ``statistic``, (lower, upper) consistency bounds (e.g. chi-square 2.5 %/97.5 %)
    panel : the plot of its group it goes on, when not the group's plot of its unit (e.g. "bias")
    """

    t_ns: np.ndarray
    values: np.ndarray
    unit: str = ""
    labels: tuple[str, ...] | None = None
    role: str = "estimate"
    of: str | None = None
    bounds: tuple[float, float] | None = None
    panel: str | None = None

    def __post_init__(self) -> None:
        self.t_ns = np.asarray(self.t_ns, dtype=np.int64)
        self.values = np.asarray(self.values)
        if self.values.shape[0] != self.t_ns.shape[0]:
            raise ValueError(f"series has {self.t_ns.shape[0]} times but {self.values.shape[0]} values")
        if self.labels is not None and (self.values.ndim != 2 or self.values.shape[1] != len(self.labels)):
            raise ValueError("labels must name each column of a 2-D series")
        if self.role not in ROLES:
            raise ValueError(f"role {self.role!r} is not one of {', '.join(ROLES)}")
        if self.of is not None:
            if self.role in ("error", "statistic"):
                raise ValueError(f"a {self.role} series belongs to no other ('of')")
            if isinstance(self.of, (tuple, list)):
                if self.role != "sd" or self.values.ndim != 2 or len(self.of) != self.values.shape[1]:
                    raise ValueError("'of' names one series per column only for a 2-D sd table")
                self.of = tuple(str(x) for x in self.of)
            elif not isinstance(self.of, str):
                raise ValueError(f"'of' must name a series, not {self.of!r}")
        if self.bounds is not None and self.role != "statistic":
            raise ValueError(f"only a statistic has consistency bounds, not a {self.role}")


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
            role: str = "estimate", of: str | Sequence[str] | None = None,
            bounds: tuple[float, float] | None = None, panel: str | None = None) -> Series:
        """Add (or replace) the series ``name``; ``role``, ``of``, ``bounds``, ``panel`` as in :class:`Series`."""
        s = Series(t_ns, values, unit, None if labels is None else tuple(labels), role, of,
                   None if bounds is None else (float(bounds[0]), float(bounds[1])), panel)
        self.series[name] = s
        return s

    def declare(self, name: str, role: str, *, of: str | Sequence[str] | None = None,
                bounds: tuple[float, float] | None = None, panel: str | None = None) -> Series:
        """Say what an existing series is (the same checks as :meth:`add`); returns it.

        For code that builds a series before it knows its role; a method's own
        trace code should pass ``role=`` to :meth:`add` instead.
        """
        s = self.series[name]
        self.series[name] = Series(s.t_ns, s.values, s.unit, s.labels, role, of,
                                   None if bounds is None else (float(bounds[0]), float(bounds[1])), panel)
        return self.series[name]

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

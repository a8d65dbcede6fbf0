"""The integrity monitor on live navigation: GNSS is cut where an alarm's evidence began.

    guard = LiveIntegrity(say=print)
    nav = LiveNav(..., on_block=guard)      # nav.live: each poll hands the guard the rows that became complete
    guard.nav = nav

At each poll of :class:`nav.live.LiveNav` the guard runs the rows that became
complete (every stream, GNSS after a cut included) through the same
:meth:`nav.integrity.Monitor.step` the offline ``seatrial integrity`` uses
(:func:`nav.integrity.offline.feed`), in time order. On an
:class:`~nav.integrity.Alarm` it calls ``nav.cut_gnss_from(alarm.start_ns)``:
the live navigation stops using GNSS from the moment the evidence began (its
Method 2 rewinds to a checkpoint before it and runs again without GNSS; the
``gnss-outage-start`` annotation is written there, so ``replay`` of the file
cuts at the same moment) and the alarm is written as a
``gnss-integrity-alarm`` annotation from its evidence start to its
detection. When every test agrees again for ``agree_s`` it says so (a
``gnss-agrees-again`` annotation); the navigation stays without GNSS: a
person decides to trust GNSS again, not the monitor.

What the guard says goes to ``say`` (one line each: the recorder's stderr
and status line) and to :attr:`events`; the annotations wait in
:attr:`annotations` for the recorder to write them.
"""

from __future__ import annotations

from collections.abc import Callable

from nav.integrity.monitor import Agree, Alarm, Monitor, MonitorConfig
from nav.integrity.offline import AGREE_LABEL, ALARM_LABEL, feed
from schemas.messages import Annotation

AUTHOR = "seatrial integrity monitor (live)"


def _when(t_ns: int) -> str:
    import datetime as dt

    return dt.datetime.fromtimestamp(t_ns / 1e9, dt.timezone.utc).strftime("%H:%M:%S UTC")


def alarm_line(a: Alarm) -> str:
    ev = ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in list(a.evidence.items())[:4])
    return (f"GNSS integrity alarm ({a.kind}): GNSS disagrees with the IMU and DVL since {_when(a.start_ns)}, "
            f"found at {_when(a.detected_ns)} ({(a.detected_ns - a.start_ns) / 1e9:.1f} s later; {ev}); "
            f"live navigation without GNSS from {_when(a.start_ns)}")


def agree_line(g: Agree) -> str:
    return (f"GNSS agrees again with the IMU and DVL since {_when(g.since_ns)} ({(g.t_ns - g.since_ns) / 1e9:.0f} s of "
            f"agreement); live navigation stays without GNSS until it is restarted")


class LiveIntegrity:
    """A ``LiveNav`` ``on_block`` callback: the monitor over each poll's new rows; alarms cut GNSS."""

    def __init__(self, config: MonitorConfig | None = None, say: Callable[[str], None] | None = None):
        self.config = config
        self.say = say
        self.nav = None               # the LiveNav whose GNSS an alarm cuts (set after building it)
        self.monitor: Monitor | None = None
        self.alarms: list[Alarm] = []
        self.agreements: list[Agree] = []
        self.events: list[str] = []
        self.annotations: list[Annotation] = []   # to write; the recorder takes them
        self.missing: str | None = None           # why the monitor cannot run yet (no DVL or heading)

    @property
    def trusted(self) -> bool:
        return self.monitor is None or self.monitor.trusted

    def status(self) -> str:
        """A short word for the status line."""
        if self.monitor is None:
            return "integrity: waiting" + (f" ({self.missing})" if self.missing else "")
        if self.alarms and not self.monitor.trusted:
            return f"integrity: ALARM {self.alarms[-1].kind}"
        if self.monitor.status().get("learning"):
            return "integrity: learning"
        return "integrity: GNSS agrees"

    def __call__(self, block) -> None:
        trial = block.rows
        if self.monitor is None:
            if not trial.dvl or not trial.heading:
                self.missing = "needs /dvl and /heading"
                return
            self.monitor = Monitor(self.config or MonitorConfig.from_trial(trial))
            self.missing = None
        alarms, agreements = feed(self.monitor, trial)
        for a in alarms:
            self.alarms.append(a)
            line = alarm_line(a)
            if self.nav is not None:
                self.nav.cut_gnss_from(a.start_ns, f"GNSS integrity alarm ({a.kind}): GNSS not used from here")
            self.annotations.append(Annotation(start_ns=int(a.start_ns), end_ns=int(max(a.start_ns, a.detected_ns)),
                                               label=ALARM_LABEL, text=line, author=AUTHOR))
            self._say(line)
        for g in agreements:
            self.agreements.append(g)
            line = agree_line(g)
            self.annotations.append(Annotation(start_ns=int(g.since_ns), end_ns=int(g.t_ns), label=AGREE_LABEL,
                                               text=line, author=AUTHOR))
            self._say(line)

    def take_annotations(self) -> list[Annotation]:
        out, self.annotations = self.annotations, []
        return out

    def _say(self, line: str) -> None:
        self.events.append(line)
        if self.say is not None:
            self.say(line)


__all__ = ["AUTHOR", "LiveIntegrity", "agree_line", "alarm_line"]

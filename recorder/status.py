"""The live status line: messages per second per device, errors, clock offset.

Drawn with rich on stderr, about four times a second, only when stderr is a
terminal (or when asked); the CLI prints a summary at the end either way.
"""

from __future__ import annotations

import math


def status_text(rec) -> str:
    """One line describing a running :class:`recorder.session.Recorder`."""
    parts = []
    for name, st in rec.processor.devices.items():
        mark = "+" if st.connected else ("=" if st.finished else "-")
        errs = st.error_total()
        parts.append(f"{name}{mark} {st.rate_hz:5.0f}/s" + (f" err {errs}" if errs else ""))
    c = rec.clock
    now = rec._mono()
    if c.synced:
        sd = c.offset_sd_ns
        sd_txt = f" ±{sd / 1e3:.0f}us" if not math.isnan(sd) else ""
        clock = f"clock {c.source} {c.offset_now_ns(now) / 1e9:+.4f}s{sd_txt} {c.drift * 1e6:+.1f}ppm"
    else:
        clock = "clock host (no GNSS time yet)"
    size = rec.output.size() / 1e6
    warn = f" | {rec.warning}" if rec.warning else ""
    return " | ".join(parts) + f" | {clock} | {size:.1f} MB {rec.output.current}{nav_text(rec)}{warn}"


def nav_text(rec) -> str:
    """`` | nav ...`` for a recording with live navigation (``--nav``): each method's state (its current position
    and how far it is behind the newest IMU sample), GNSS in use or not."""
    nav = getattr(rec, "nav", None)
    if nav is None:
        return ""
    parts = []
    for name, r in nav.runners.items():
        short = name.replace("method", "M")
        if name in nav.errors:
            parts.append(f"{short} FAILED")
        elif r.state is None:
            parts.append(f"{short} " + ("aligning" if name == "method2" else "waits for the outage"))
        else:
            parts.append(short + _current(nav, name))
    gnss = "GNSS in use" if nav.cut_ns is None or (nav.horizon_ns or 0) < nav.cut_ns else "DEAD RECKONING"
    guard = getattr(nav, "guard", None)
    return " | nav " + " ".join(parts) + f" {gnss}" + (f" | {guard.status()}" if guard is not None else "")


def _current(nav, name: str) -> str:
    """`` 35.12345N 139.81234E 0.28s``: a method's current position (Method 1's provisional, nav.live) and its lag
    behind the newest IMU sample, with its final rows' lag where they are behind it (`` final 1.10s``); before its
    first row, the lag of the data it has taken."""
    newest = nav.newest_imu_ns
    m = nav.current.get(name)
    if m is None or newest is None:
        taken = nav.taken_ns(name)
        return "" if taken is None or newest is None else f" {(newest - taken) / 1e9:.2f}s"
    lat, lon = m.latitude_deg, m.longitude_deg
    text = (f" {abs(lat):.5f}{'N' if lat >= 0 else 'S'} {abs(lon):.5f}{'E' if lon >= 0 else 'W'}"
            f" {(newest - m.time_ns) / 1e9:.2f}s")
    final = nav.final_ns(name)
    if final is not None and final < m.time_ns:
        text += f" final {(newest - final) / 1e9:.2f}s"
    return text


class StatusLine:
    """A rich Live line on stderr, updated from the recorder's on_status hook."""

    def __init__(self, console=None, hint: str = ""):
        from rich.console import Console
        from rich.live import Live
        from rich.text import Text

        self._Text = Text
        #: shown after the status, e.g. "m: mark"
        self.hint = hint
        self.console = console or Console(stderr=True)
        self._live = Live(Text(""), console=self.console, refresh_per_second=4, transient=True)
        self._live.start()

    def __call__(self, rec) -> None:
        text = status_text(rec) + (f" | {self.hint}" if self.hint else "")
        self._live.update(self._Text(text, overflow="ellipsis", no_wrap=True))

    def stop(self) -> None:
        self._live.stop()


__all__ = ["StatusLine", "status_text"]

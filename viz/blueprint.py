"""The default layout embedded in every seatrial recording.

Left: the map (tracks, GNSS leg, outage start) above the vessel's attitude in
3D beside the results and the event log. Right: tabs of time series - errors
of all methods, attitude against the gyrocompass and FOG, speeds - then one
tab per method with one plot per group of its intermediates. The time panel
shows the sensor-time timeline with the GNSS outage selected.
"""

from __future__ import annotations

from collections.abc import Iterable

import rerun as rr
import rerun.blueprint as rrb

from viz import layout as L


#: what the plots of a live recording show: the last minutes up to now
LIVE_WINDOW_S = 600.0


def _time_axis(live: bool = False) -> rrb.TimeAxis:
    if live:
        window = rr.TimeRange(start=rr.TimeRangeBoundary.cursor_relative(seconds=-LIVE_WINDOW_S),
                              end=rr.TimeRangeBoundary.cursor_relative(seconds=0.0))
        return rrb.TimeAxis(view_range=window)
    # the whole trial, not a window around the time cursor
    whole = rr.TimeRange(start=rr.TimeRangeBoundary.infinite(), end=rr.TimeRangeBoundary.infinite())
    return rrb.TimeAxis(view_range=whole)


def _y_axis(origin: str, ranges: dict[str, tuple[float, float]]) -> rrb.ScalarAxis | None:
    """The y range that holds every series under origin, with a margin."""
    inside = [r for p, r in ranges.items() if p == origin or p.startswith(origin + "/")]
    if not inside:
        return None
    lo, hi = min(r[0] for r in inside), max(r[1] for r in inside)
    pad = 0.06 * (hi - lo) if hi > lo else max(abs(hi) * 0.1, 1e-3)
    return rrb.ScalarAxis(range=(lo - pad, hi + pad))


def _plot(origin: str, name: str, ranges: dict[str, tuple[float, float]] | None = None, *,
          contents: list[str] | None = None, y_paths: list[str] | None = None, live: bool = False) -> rrb.TimeSeriesView:
    ranges = ranges or {}
    if y_paths is None:
        axis_y = _y_axis(origin, ranges)
    else:
        sub = {p: r for p, r in ranges.items() if any(p == q or p.startswith(q + "/") for q in y_paths)}
        axis_y = _y_axis(origin, sub)
    return rrb.TimeSeriesView(origin=origin, name=name, contents=contents or "$origin/**", axis_x=_time_axis(live),
                              axis_y=axis_y, plot_legend=rrb.PlotLegend(rrb.components.Corner2D.LeftTop))


def _stack(views: list, name: str):
    """A few plots stacked; many in a grid of two columns."""
    return rrb.Vertical(*views, name=name) if len(views) <= 4 else rrb.Grid(*views, grid_columns=2, name=name)


#: method groups shown after the others in a method's tab
LAST_GROUPS = {"solution", "reference", "position"}

ERROR_TITLES = {
    "horizontal": "Horizontal error (m)", "north": "North error (m)", "east": "East error (m)",
    "heading": "Heading error (deg)", "speed": "Speed error (m/s): methods and the DVL alone",
    "roll": "Roll error (deg)", "pitch": "Pitch error (deg)",
}


def _has(paths: set[str], prefix: str) -> bool:
    return any(p == prefix or p.startswith(prefix + "/") for p in paths)


def default_blueprint(
    paths: Iterable[str],
    methods: dict[str, list],
    *,
    time_range_ns: tuple[int, int] | None = None,
    outage_range_ns: tuple[int, int] | None = None,
    ranges: dict[str, tuple[float, float]] | None = None,
    map_zoom: float | None = None,
    active_tab: int | str = 0,
    live: bool = False,
) -> rrb.Blueprint:
    """The layout for a recording whose entities are ``paths``.

    Parameters
    ----------
    paths : every entity path the recording holds
    methods : method name -> [(group, [(plot title, [entity paths])])]: its own series, one
        sub-tab per group, one plot per unit shown
    time_range_ns : (start, end) of the trial, int ns, for the time panel
    outage_range_ns : (start, end) of the GNSS outage, selected in the time panel
    ranges : entity path -> (min, max) of its plotted values: each plot's default y range
    map_zoom : web-map zoom level at which the tracks fit
    active_tab : the right-hand tab shown first (index or name)
    live : a live recording: plots follow the last minutes, raw sensor plots added
    """
    ranges = ranges or {}
    paths = set(paths)
    left_top: list[rrb.View | rrb.Container] = []
    if _has(paths, L.MAP):
        left_top.append(rrb.MapView(origin=L.MAP, name="Map", zoom=None if map_zoom is None else rrb.archetypes.MapZoom(map_zoom)))
    bottom: list[rrb.View] = []
    if _has(paths, L.WORLD):
        bottom.append(rrb.Spatial3DView(
            origin=L.WORLD, name="Vessel attitude (FRD body in NED)",
            eye_controls=rrb.EyeControls3D(kind=rrb.components.Eye3DKind.Orbital, position=[-38.0, -30.0, -34.0],
                                           look_target=[0.0, 0.0, 0.0], eye_up=[0.0, 0.0, -1.0]),
            line_grid=rrb.LineGrid3D(visible=False)))
    info: list[rrb.View] = []
    if L.SUMMARY in paths:
        info.append(rrb.TextDocumentView(origin=L.SUMMARY, name="Results"))
    if L.CARD in paths:
        info.append(rrb.TextDocumentView(origin=L.CARD, name="Trial card"))
    if _has(paths, L.EVENTS):
        info.append(rrb.TextLogView(origin=L.EVENTS, name="Events"))
    if info:
        bottom.append(rrb.Tabs(*info, active_tab=0))
    left_parts: list[rrb.View | rrb.Container] = list(left_top)
    if bottom:
        left_parts.append(rrb.Horizontal(*bottom) if len(bottom) > 1 else bottom[0])
    left = rrb.Vertical(*left_parts, row_shares=[3, 2][: len(left_parts)]) if left_parts else None

    tabs: list[rrb.Container] = []
    position = [p for p in ("horizontal", "north", "east") if _has(paths, f"{L.ERRORS}/{p}")]
    if position:
        tabs.append(rrb.Vertical(*[_plot(f"{L.ERRORS}/{p}", ERROR_TITLES[p], ranges) for p in position],
                                 name="Position error"))
    others = sorted({p.split("/")[2] for p in paths if p.startswith(L.ERRORS + "/") and len(p.split("/")) > 3}
                    - set(position), key=lambda p: (list(ERROR_TITLES).index(p) if p in ERROR_TITLES else 99, p))
    if others:
        tabs.append(_stack([_plot(f"{L.ERRORS}/{p}", ERROR_TITLES.get(p, f"{p.replace('_', ' ')} error"), ranges)
                            for p in others], name="Heading & speed error"))
    att = [p for p in ("heading", "roll", "pitch") if _has(paths, f"{L.ATTITUDE}/{p}")]
    if att:
        titles = {"heading": "Heading vs gyrocompass (deg)", "roll": "Roll vs FOG (deg)",
                  "pitch": "Pitch vs FOG (deg)"}
        tabs.append(rrb.Vertical(*[_plot(f"{L.ATTITUDE}/{p}", titles[p], ranges, live=live) for p in att],
                                 name="Attitude"))
    if _has(paths, L.SPEED):
        tabs.append(rrb.Vertical(_plot(L.SPEED, "Speed over ground (m/s): GNSS, DVL raw, speed KF, INS", ranges,
                                       live=live), name="Speed"))
    sensors = [p for p in paths if p.startswith("/sensors/")]
    if sensors:
        titles = {"/sensors/imu/gyro": "IMU angular rate (deg/s)", "/sensors/imu/accel": "IMU specific force (m/s^2)",
                  "/sensors/imu/temperature": "IMU temperature (C)", "/sensors/dvl/velocity": "DVL bottom track (m/s)",
                  "/sensors/dvl/depth": "DVL depth (m)"}
        tabs.append(_stack([_plot(p, titles.get(p, p.rsplit("/", 1)[-1]), ranges, live=live) for p in sensors],
                           name="Sensors"))
    for method in sorted(methods, key=L.method_sort_key):
        groups = []
        # what explains a drift first; the navigated solution itself last (it is on the map and in Errors)
        ordered = sorted(methods[method], key=lambda gp: gp[0] in LAST_GROUPS)
        for group, plots in ordered:
            views = [_plot(f"/{method}/{L.entity_part(group)}", title, ranges,
                           contents=[f"+ {p}/**" for p in plot_paths],
                           y_paths=plot_paths)
                     for title, plot_paths in plots if any(_has(paths, p) for p in plot_paths)]
            if views:
                groups.append(_stack(views, name=group.replace("_", " ")))
        if groups:
            tabs.append(rrb.Tabs(*groups, active_tab=0, name=L.method_title(method)))
    if isinstance(active_tab, str):  # rerun matches names of views only, not of containers
        names = [getattr(t, "name", None) for t in tabs]
        active_tab = names.index(active_tab) if active_tab in names else 0
    right = rrb.Tabs(*tabs, active_tab=min(active_tab, max(len(tabs) - 1, 0))) if tabs else None

    parts = [p for p in (left, right) if p is not None]
    if not parts:
        root = rrb.Vertical()
    elif len(parts) == 2:
        root = rrb.Horizontal(*parts, column_shares=[2, 3])
    else:
        root = parts[0]
    time_panel = rrb.TimePanel(
        timeline=L.TIMELINE, state="collapsed", play_state="following",
        time_selection=None if outage_range_ns is None or live else rr.encodings.AbsoluteTimeRange(
            min=rr.TimeInt(nanos=int(outage_range_ns[0])), max=rr.TimeInt(nanos=int(outage_range_ns[1]))),
    )
    return rrb.Blueprint(root, time_panel, rrb.BlueprintPanel(state="collapsed"),
                         rrb.SelectionPanel(state="collapsed"), auto_layout=False, auto_views=False)

"""Method 1, the IMU temperature watch on 1 s means. See :mod:`nav.method1`."""

from __future__ import annotations

import numpy as np

from nav.method1.state import State


def _temperature_means(r: State, temp: np.ndarray) -> None:
    """The 1 s means (``temp_m`` samples each, from the first sample) of the IMU temperature as the seconds end."""
    m = r.temp_m
    temp = np.concatenate([r.temp_part, temp]) if len(r.temp_part) else temp
    nb = len(temp) // m
    if nb:
        r.temp_1s_g.extend(temp[: nb * m].reshape(nb, m).mean(axis=1), fresh=True)
    r.temp_part = temp[nb * m:].copy()


def _temperature(r: State) -> None:
    """7. The IMU temperature on 1 s means: the reference before the outage, then the change and its crossings."""
    m = r.temp_m
    b0, b1 = len(r.temp_t_g), len(r.temp_1s_g)
    if b1 > b0:
        imu_t = r.imu_t
        r.temp_t_g.extend(imu_t[b0 * m: b1 * m: m] + (imu_t[m - 1] - imu_t[0]) // 2)
    t, temp = r.temp_t_g.a, r.temp_1s_g.a
    if not r.temp_ready:
        if not (r.finished or (len(t) and t[-1] >= r.outage_start_ns)):
            return
        r.temp_ready = True
        r.temp_ref = _temperature_reference(t, temp, r.outage_start_ns)
    k0 = int(np.searchsorted(t, r.outage_start_ns, "left")) + len(r.temp_change_g)
    if k0 >= len(t):
        return
    change = temp[k0:] - r.temp_ref
    r.temp_change_g.extend(change, fresh=True)
    if not np.isfinite(r.temp_ref):
        return
    range_c = float(r.cfg["temperature_range_c"])
    for tk, ck in zip(t[k0:], change):     # judged on 1 s means (nav.temperature.watch)
        out = abs(ck) > range_c
        if out and not r.temp_out:
            r.trace.event(int(tk), "temperature", (
                f"IMU temperature {r.temp_ref + ck:.2f} C is {ck:+.2f} C from {r.temp_ref:.2f} C at the outage start "
                f"(beyond +/-{range_c:g} C): the yaw-rate bias may have moved"), "warning")
        elif r.temp_out and not out:
            r.trace.event(int(tk), "temperature", f"IMU temperature back within +/-{range_c:g} C of {r.temp_ref:.2f} C",
                          "info")
        r.temp_out = out


def _temperature_reference(t, temp, outage_start_ns, window_s: float = 60.0):
    """The mean 1 s temperature over the minute before the outage (any before it if none); NaN without a sensor."""
    before = (t < outage_start_ns) & (t >= outage_start_ns - int(window_s * 1e9)) & np.isfinite(temp)
    if not before.any():
        before = (t < outage_start_ns) & np.isfinite(temp)
    return float(np.mean(temp[before])) if before.any() else float("nan")

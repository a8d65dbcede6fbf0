"""Live data to a Rerun viewer while recording: ``LiveLogger`` (the recorder's ``--rerun``).

The same entity layout as a replay (:mod:`viz.layout`), one ``rr.log`` per
sample (``send_columns`` is for whole series), the mounting frames static.
The recorder hands every parsed message to :meth:`LiveLogger.on_message`,
which never raises: a logging problem is counted, never allowed to stop a
recording.

Where the data goes (``spec``, as given to ``seatrial record --rerun``):

``spawn`` (default)
    start a Rerun viewer (or use the one already listening on the port) and
    stream to it;
``serve`` or ``serve:PORT``
    start a gRPC server only (``rerun --serve-grpc``) for viewers to connect
    to later (``rerun rerun+http://127.0.0.1:PORT/proxy``);
``spawn@ADDR``, ``serve[:PORT]@ADDR``
    the same, listening on ADDR (e.g. ``serve@0.0.0.0`` for every interface);
``FILE.rrd``
    write a recording file;
anything else
    a viewer's address to connect to (``rerun+http://host:9876/proxy``,
    ``host:9876`` or a port).

Any server or viewer started here listens on 127.0.0.1 only, unless
``bind`` (or ``@ADDR``) says otherwise (Rerun's own default is 0.0.0.0, every interface: on a
ship's network that exposes the data to every machine on it).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from viz import layout as L
from viz.errors import ViewerError

DEFAULT_PORT = 9876
DEFAULT_BIND = "127.0.0.1"
#: the IMU is drawn at this rate at most (the recorder runs at 100 Hz and more)
MAX_IMU_HZ = 25.0
#: the vessel's attitude in 3D at this rate at most
MAX_ATTITUDE_HZ = 10.0
#: the map's GNSS track is re-drawn this often (s), thinned to this rate (Hz)
TRACK_EVERY_S = 10.0
TRACK_RATE_HZ = 1.0

SENSORS = "/sensors"


def rerun_executable() -> str:
    """The rerun viewer binary of the installed rerun-sdk (not the Python shim), or the one on PATH."""
    override = os.environ.get("SEATRIAL_RERUN")
    if override:
        return override
    try:
        import importlib.util

        spec = importlib.util.find_spec("rerun_cli")
        if spec and spec.origin:
            exe = Path(spec.origin).parent / ("rerun.exe" if sys.platform == "win32" else "rerun")
            if exe.is_file():
                return str(exe)
    except (ImportError, ValueError):
        pass
    exe = shutil.which("rerun")
    if exe is None:
        raise ViewerError("the Rerun viewer is not installed (pip install rerun-sdk)")
    return exe


def _listening(host: str, port: int) -> bool:
    """Whether something accepts connections on host:port (a loopback self-connect does not count)."""
    try:
        with socket.create_connection((host if host not in ("0.0.0.0", "::") else "127.0.0.1", port), timeout=0.2) as s:
            # polling a free port of the ephemeral range can connect a socket to itself (TCP simultaneous open)
            return s.getsockname() != s.getpeername()
    except OSError:
        return False


def free_port(host: str = DEFAULT_BIND) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _wait_listening(proc: subprocess.Popen, host: str, port: int, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if _listening(host, port):
            return
        if proc.poll() is not None:
            raise ViewerError(f"{what} exited at once (code {proc.returncode}): is a display available?")
        time.sleep(0.05)
    raise ViewerError(f"{what} did not start listening on {host}:{port} within {timeout_s:.0f} s")


def parse_spec(spec: str | None) -> tuple[str, Any]:
    """(mode, target) from a --rerun spec: ("spawn", port), ("serve", port), ("save", path), ("connect", url)."""
    s = (spec or "spawn").strip()
    if s == "spawn":
        return "spawn", DEFAULT_PORT
    if s.startswith("spawn:"):
        return "spawn", _port(s[6:])
    if s == "serve":
        return "serve", DEFAULT_PORT
    if s.startswith("serve:"):
        return "serve", _port(s[6:])
    if s.endswith(".rrd"):
        return "save", s
    if s.startswith(("rerun://", "rerun+http://", "rerun+https://")):
        return "connect", s
    if s.isdigit():
        return "connect", f"rerun+http://127.0.0.1:{_port(s)}/proxy"
    host, sep, port = s.rpartition(":")
    if sep and port.isdigit() and host:
        return "connect", f"rerun+http://{host}:{_port(port)}/proxy"
    raise ValueError(f"--rerun {spec!r}: give spawn, serve[:PORT], FILE.rrd or a viewer address (host:port)")


def split_bind(spec: str | None) -> tuple[str | None, str | None]:
    """``serve:9877@0.0.0.0`` -> (``serve:9877``, ``0.0.0.0``): the address a started server listens on."""
    if spec and spec.startswith(("spawn", "serve")) and "@" in spec:
        head, _, addr = spec.partition("@")
        if not addr:
            raise ValueError(f"--rerun {spec!r}: give the address to listen on after @ (e.g. serve@0.0.0.0)")
        return head, addr
    return spec, None


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise ValueError(f"not a port number: {text!r}") from None
    if not 0 < port < 65536:
        raise ValueError(f"port out of range: {port}")
    return port


class LiveLogger:
    """Stream a recording's parsed messages to Rerun as they arrive.

    Parameters
    ----------
    spec : where to (module docstring): "spawn", "serve[:PORT]", "FILE.rrd" or a viewer address
    mounting : device -> {"lever_arm_m": [x, y, z], "misalignment_deg": [r, p, y]} (static frames)
    bind : address a server or viewer started here listens on (default 127.0.0.1)
    max_imu_hz : IMU samples drawn per second at most
    executable : the rerun binary (default: rerun-sdk's)
    """

    def __init__(self, spec: str | None = "spawn", *, mounting: dict | None = None, vessel_length_m: float = 50.0,
                 bind: str = DEFAULT_BIND, max_imu_hz: float = MAX_IMU_HZ, executable: str | None = None,
                 application_id: str = L.APPLICATION_ID, start_timeout_s: float = 15.0) -> None:
        import rerun as rr

        spec, asked = split_bind(spec)
        self.mode, target = parse_spec(spec)
        self.bind = asked or bind
        self.process: subprocess.Popen | None = None
        self.url: str | None = None
        self.path: str | None = None
        self.errors = 0
        self.last_error: str | None = None
        self.counts: dict[str, int] = {}
        self._imu_every_ns = 0 if not max_imu_hz else int(1e9 / max_imu_hz)
        self._att_every_ns = int(1e9 / MAX_ATTITUDE_HZ)
        self._last: dict[str, int] = {}
        self._roll_pitch = (0.0, 0.0)
        self._track_t: list[int] = []
        self._track: list[tuple[float, float]] = []
        self._track_logged_ns = 0
        self._nav_tracks: dict[str, list] = {}   # method -> [[(t_ns, lat_deg, lon_deg)], last drawn t_ns]
        self._denied: set[str] = set()
        self._provisional: set[str] = set()      # methods whose current position is their provisional rows
        self._closed = False
        self.rec = rr.RecordingStream(application_id, recording_id=str(uuid.uuid4()))
        blueprint = live_blueprint()
        if self.mode == "save":
            self.path = str(target)
            parent = Path(self.path).parent
            if not parent.is_dir():
                raise ViewerError(f"{self.path}: folder {parent} does not exist")
            self.rec.save(self.path, default_blueprint=blueprint)
        elif self.mode == "connect":
            self.url = str(target)
            self.rec.connect_grpc(self.url, default_blueprint=blueprint)
        else:
            port = int(target)
            exe = executable or rerun_executable()
            if self.mode == "spawn" and _listening("127.0.0.1", port):
                pass  # a viewer is already there: use it
            else:
                if self.mode == "spawn":
                    args = [exe, "--port", str(port), "--bind", self.bind, "--memory-limit", "50%"]
                    what = "the Rerun viewer"
                else:
                    args = [exe, "--serve-grpc", "--port", str(port), "--bind", self.bind, "--server-memory-limit", "1GiB"]
                    what = "the Rerun gRPC server"
                env = dict(os.environ, RERUN_APP_ONLY="true")
                try:
                    self.process = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                                    stderr=subprocess.DEVNULL, env=env,
                                                    start_new_session=self.mode == "spawn")
                except OSError as exc:
                    raise ViewerError(f"cannot start {what} ({exe}): {exc.strerror or exc}") from None
                _wait_listening(self.process, self.bind, port, start_timeout_s, what)
            self.url = f"rerun+http://127.0.0.1:{port}/proxy"
            self.rec.connect_grpc(self.url, default_blueprint=blueprint)
        self._log_styles()
        if mounting:
            self.log_mounting(mounting, vessel_length_m)

    # ------------------------------------------------------------------ construction for the recorder

    @classmethod
    def for_recorder(cls, spec: str | None, config) -> LiveLogger:
        """From ``seatrial record --rerun [SPEC]`` and the trial config (its mounting frames)."""
        mounting = None
        info = getattr(config, "dataset_info", None)
        if callable(info):
            mounting = info().get("mounting")
        return cls(spec, mounting=mounting)

    # ------------------------------------------------------------------ logging

    def _log_styles(self) -> None:
        """Names and colours of the live plots, once, static (as a replay has them)."""
        import rerun as rr

        xyz = [(255, 70, 70), (70, 220, 70), (80, 130, 255)]
        lines = {
            f"{L.ATTITUDE}/heading/gyrocompass": (["gyrocompass"], [L.SENSOR_COLOR]),
            f"{L.ATTITUDE}/roll/fog": (["FOG"], [L.SENSOR_COLOR]),
            f"{L.ATTITUDE}/pitch/fog": (["FOG"], [L.SENSOR_COLOR]),
            f"{L.SPEED}/gnss": (["GNSS"], [L.GNSS_COLOR]),
            f"{SENSORS}/imu/gyro": (["x (deg/s)", "y (deg/s)", "z (deg/s)"], xyz),
            f"{SENSORS}/imu/accel": (["x (m/s^2)", "y (m/s^2)", "z (m/s^2)"], xyz),
            f"{SENSORS}/imu/temperature": (["temperature (C)"], [L.SENSOR_COLOR]),
            f"{SENSORS}/dvl/velocity": (["x (m/s)", "y (m/s)", "z (m/s)"], xyz),
            f"{SENSORS}/dvl/depth": (["depth (m)"], [L.DVL_COLOR]),
        }
        for path, (names, colors) in lines.items():
            self.rec.log(path, rr.SeriesLines(names=names, colors=colors), static=True)
        self.rec.log(f"{L.SPEED}/dvl_raw", rr.SeriesPoints(names=["DVL raw (bottom track)"], colors=[L.DVL_COLOR],
                                                           markers=["Circle"], marker_sizes=[1.5]), static=True)

    def _at(self, t_ns: int) -> None:
        self.rec.set_time(L.TIMELINE, timestamp=np.datetime64(int(t_ns), "ns"))

    def log_mounting(self, mounting: dict, vessel_length_m: float = 50.0) -> None:
        """The hull, the FRD body axes and each device's mounting frame, static."""
        from nav.dataset import Trial
        from viz.recording import _Plan, _plan_world, send_plan

        plan = _Plan()
        _plan_world(plan, Trial(streams={}, info={"mounting": mounting, "vessel": {"length_m": vessel_length_m}}),
                    {}, None)
        send_plan(self.rec, plan)

    def imu(self, t_ns: int, omega_ib_b, f_ib_b, temperature_c: float | None = None) -> None:
        if t_ns - self._last.get("imu", -(1 << 62)) < self._imu_every_ns:
            return
        import rerun as rr

        self._last["imu"] = t_ns
        self._at(t_ns)
        self.rec.log(f"{SENSORS}/imu/gyro", rr.Scalars(np.rad2deg(np.asarray(omega_ib_b, dtype=np.float64))))
        self.rec.log(f"{SENSORS}/imu/accel", rr.Scalars(np.asarray(f_ib_b, dtype=np.float64)))
        if temperature_c is not None:
            self.rec.log(f"{SENSORS}/imu/temperature", rr.Scalars(float(temperature_c)))

    def dvl(self, t_ns: int, v_d, bottom_lock: bool, depth_m: float | None = None) -> None:
        import rerun as rr

        self._at(t_ns)
        v = np.asarray(v_d, dtype=np.float64)
        if bottom_lock:
            self.rec.log(f"{L.SPEED}/dvl_raw", rr.Scalars(float(np.hypot(v[0], v[1]))))
            self.rec.log(f"{SENSORS}/dvl/velocity", rr.Scalars(v))
        else:
            self.rec.log(f"{L.EVENTS}/recorder", rr.TextLog("bottom-lock-lost: DVL has no bottom lock", level="WARN"))
        if depth_m:
            self.rec.log(f"{SENSORS}/dvl/depth", rr.Scalars(float(depth_m)))

    def gnss_fix(self, t_ns: int, lat_rad: float, lon_rad: float) -> None:
        import rerun as rr

        self._at(t_ns)
        ll = [np.rad2deg(lat_rad), np.rad2deg(lon_rad)]
        self.rec.log(f"{L.MAP}/reference/position", rr.GeoPoints(lat_lon=[ll], radii=rr.Radius.ui_points(6.0),
                                                                   colors=[L.REFERENCE_COLOR]))
        if not self._track_t or t_ns - self._track_t[-1] >= 1e9 / TRACK_RATE_HZ:
            self._track_t.append(t_ns)
            self._track.append((ll[0], ll[1]))
        if len(self._track) >= 2 and t_ns - self._track_logged_ns >= TRACK_EVERY_S * 1e9:
            self._track_logged_ns = t_ns
            self.rec.log(f"{L.MAP}/gnss_leg", rr.GeoLineStrings(lat_lon=[np.asarray(self._track)],
                                                                 radii=rr.Radius.ui_points(3.0), colors=[L.GNSS_COLOR]))

    def nav_solution(self, t_ns: int, method: str, lat_rad: float, lon_rad: float, heading_rad: float,
                     speed_mps: float, gnss_denied: bool) -> None:
        """A live navigation solution (``seatrial record --nav``): its position on the map (the track
        re-drawn as the GNSS leg's), heading and speed beside the sensors', and the moment GNSS stops being used.
        The position marker is the method's current position: its provisional rows once it gives them
        (:meth:`nav_provisional`), the track and the plots its final rows."""
        import rerun as rr

        self._at(t_ns)
        color = L.method_color(["method1", "method2"], method)
        ll = [float(np.rad2deg(lat_rad)), float(np.rad2deg(lon_rad))]
        if method not in self._provisional:
            self.rec.log(f"{L.MAP}/{method}/position", rr.GeoPoints(lat_lon=[ll], radii=rr.Radius.ui_points(6.0),
                                                                    colors=[color]))
        track = self._nav_tracks.setdefault(method, [[], 0])
        if not track[0] or t_ns - track[0][-1][0] >= 1e9 / TRACK_RATE_HZ:
            track[0].append((t_ns, ll[0], ll[1]))
        if len(track[0]) >= 2 and t_ns - track[1] >= TRACK_EVERY_S * 1e9:
            track[1] = t_ns
            self.rec.log(f"{L.MAP}/{method}", rr.GeoLineStrings(lat_lon=[np.asarray(track[0])[:, 1:]],
                                                                radii=rr.Radius.ui_points(3.0), colors=[color]))
        if np.isfinite(heading_rad):
            self.rec.log(f"{L.ATTITUDE}/heading/{method}", rr.Scalars(float(np.rad2deg(heading_rad) % 360.0)))
        self.rec.log(f"{L.SPEED}/{method}", rr.Scalars(float(speed_mps)))
        if gnss_denied and method not in self._denied:
            self._denied.add(method)
            self.event(t_ns, "outage-start", f"{method}: GNSS no longer used, dead reckoning from here", "warn")

    def nav_provisional(self, t_ns: int, method: str, lat_rad: float, lon_rad: float) -> None:
        """A method's provisional position (``/nav/method1/provisional``: the last final row carried on to the newest
        data, nav.live): the position marker on the map; the track stays the final rows'."""
        import rerun as rr

        self._at(t_ns)
        self._provisional.add(method)
        color = L.method_color(["method1", "method2"], method)
        ll = [float(np.rad2deg(lat_rad)), float(np.rad2deg(lon_rad))]
        self.rec.log(f"{L.MAP}/{method}/position", rr.GeoPoints(lat_lon=[ll], radii=rr.Radius.ui_points(6.0),
                                                                colors=[color]))

    def gnss_velocity(self, t_ns: int, speed_mps: float) -> None:
        import rerun as rr

        self._at(t_ns)
        self.rec.log(f"{L.SPEED}/gnss", rr.Scalars(float(speed_mps)))

    def heading(self, t_ns: int, heading_rad: float) -> None:
        import rerun as rr

        self._at(t_ns)
        self.rec.log(f"{L.ATTITUDE}/heading/gyrocompass", rr.Scalars(float(np.rad2deg(heading_rad) % 360.0)))
        if t_ns - self._last.get("att", -(1 << 62)) >= self._att_every_ns:
            self._last["att"] = t_ns
            q = L.euler_to_q_nb_wxyz(self._roll_pitch[0], self._roll_pitch[1], heading_rad)
            self.rec.log(L.VESSEL, rr.Transform3D(quaternion=L.q_wxyz_to_xyzw(q[0])))

    def attitude(self, t_ns: int, roll_rad: float, pitch_rad: float) -> None:
        import rerun as rr

        self._at(t_ns)
        self._roll_pitch = (float(roll_rad), float(pitch_rad))
        self.rec.log(f"{L.ATTITUDE}/roll/fog", rr.Scalars(float(np.rad2deg(roll_rad))))
        self.rec.log(f"{L.ATTITUDE}/pitch/fog", rr.Scalars(float(np.rad2deg(pitch_rad))))

    def event(self, t_ns: int, kind: str, text: str, level: str = "info") -> None:
        import rerun as rr

        self._at(t_ns)
        self.rec.log(f"{L.EVENTS}/recorder", rr.TextLog(f"{kind}: {text}", level=L.text_level(level)))

    # ------------------------------------------------------------------ the recorder's callback

    def on_message(self, topic: str, message, log_time_ns: int) -> None:
        """One parsed message from the recorder; never raises (a failure is counted in ``errors``)."""
        if self._closed:
            return
        try:
            self._dispatch(topic, message, int(log_time_ns))
        except Exception as exc:  # a viewer problem must never stop a recording
            self.errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"

    __call__ = on_message

    def _dispatch(self, topic: str, m, log_time_ns: int) -> None:
        t = int(getattr(m, "time_ns", 0) or log_time_ns)
        self.counts[topic] = self.counts.get(topic, 0) + 1
        if topic.endswith("/imu"):
            w, f = m.angular_velocity_b, m.specific_force_b
            self.imu(t, (w.x, w.y, w.z), (f.x, f.y, f.z), m.temperature_c)
        elif topic.endswith("/dvl"):
            v = m.bottom_velocity_d
            self.dvl(t, (v.x, v.y, v.z), bool(m.bottom_lock), m.depth_m)
        elif topic.endswith("/gnss/fix"):
            if m.quality:
                self.gnss_fix(t, np.deg2rad(m.latitude_deg), np.deg2rad(m.longitude_deg))
        elif topic.endswith("/gnss/velocity"):
            self.gnss_velocity(t, m.speed_mps)
        elif topic.endswith("/heading"):
            if getattr(m, "valid", True):
                self.heading(t, m.heading_rad)
        elif topic.endswith("/attitude/reference"):
            self.attitude(t, m.roll_rad, m.pitch_rad)
        elif topic.startswith("/nav/") and topic.endswith("/solution"):
            self.nav_solution(t, m.method or topic.split("/")[2], np.deg2rad(m.latitude_deg), np.deg2rad(m.longitude_deg),
                              m.yaw_rad, float(np.hypot(m.v_n.x, m.v_n.y)), bool(m.gnss_denied))
        elif topic.startswith("/nav/") and topic.endswith("/provisional"):
            self.nav_provisional(t, m.method or topic.split("/")[2], np.deg2rad(m.latitude_deg),
                                 np.deg2rad(m.longitude_deg))
        elif topic.endswith("/annotations"):
            self.event(int(m.start_ns or t), m.label or "annotation", m.text)

    # ------------------------------------------------------------------ end

    def close(self) -> None:
        """Flush and disconnect; stop a gRPC server started here (a spawned viewer stays open)."""
        if self._closed:
            return
        self._closed = True
        try:
            self.rec.flush(timeout_sec=5.0)
        except Exception:
            pass
        try:
            self.rec.disconnect()
        except Exception:
            pass
        if self.process is not None and self.mode == "serve" and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=5)

    def __enter__(self) -> LiveLogger:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


#: the entity paths a live recording fills (its blueprint is built from them)
LIVE_PATHS = (
    f"{L.MAP}/reference/position", f"{L.MAP}/gnss_leg", L.WORLD, L.VESSEL,
    f"{L.ATTITUDE}/heading/gyrocompass", f"{L.ATTITUDE}/roll/fog", f"{L.ATTITUDE}/pitch/fog",
    f"{L.SPEED}/gnss", f"{L.SPEED}/dvl_raw", f"{SENSORS}/imu/gyro", f"{SENSORS}/imu/accel",
    f"{SENSORS}/imu/temperature", f"{SENSORS}/dvl/velocity", f"{SENSORS}/dvl/depth", f"{L.EVENTS}/recorder",
)


def live_blueprint():
    """The replay layout for the live paths, plots following the last minutes."""
    from viz.blueprint import default_blueprint

    return default_blueprint(LIVE_PATHS, {}, live=True)

"""Marks sent to a running recorder: ``seatrial mark "GNSS interference on the ECDIS"``.

    default_socket_path() -> str                 # this process's: <folder>/record-<pid>.sock
    MarkServer(path, monotonic).start() -> (ok, why); .take() -> list[dict]; .close()
    send_mark(text, label="note", path=None, author=None) -> dict   # the client
    KeyMarks(fd, on_key).start() / .close()      # the status line's ``m`` key

The recorder listens on a Unix socket that only this user can reach: it is
created with mode 0600 in a folder of mode 0700 that must belong to this
user (``$XDG_RUNTIME_DIR/seatrial/``, else ``/tmp/seatrial-<uid>/``; one
``record-<pid>.sock`` per recorder), and a connection from another user id
is refused (``SO_PEERCRED``). ``seatrial mark`` finds the one recorder
listening there (with several, ``--socket`` chooses). A client sends one JSON line (``text``,
``label``, ``author``, ``created_ns``) and gets one back (``ok``, ``id`` or
``error``). The server thread only stamps each mark with the recorder's
monotonic clock and queues it; the recorder's loop turns it into an
annotation with its GNSS-disciplined clock and writes it (so nothing but the
loop touches the file).
"""

from __future__ import annotations

import getpass
import json
import os
import queue
import socket
import stat
import struct
import threading
import time
import uuid

MAX_LINE = 4096


class MarkError(Exception):
    """A mark cannot be sent (no recorder running, a socket that is not private, a refused mark)."""


def socket_folder() -> str:
    base = os.environ.get("XDG_RUNTIME_DIR")
    return os.path.join(base, "seatrial") if base and os.path.isdir(base) else f"/tmp/seatrial-{os.getuid()}"


def default_socket_path() -> str:
    """This process's socket, were it a recorder."""
    return os.path.join(socket_folder(), f"record-{os.getpid()}.sock")


def _live(path: str) -> bool:
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    probe.settimeout(0.5)
    try:
        probe.connect(path)
        return True
    except OSError:
        return False
    finally:
        probe.close()


def running_recorders(folder: str | None = None) -> list[str]:
    """The sockets of the recorders listening now."""
    import glob

    return [p for p in sorted(glob.glob(os.path.join(folder or socket_folder(), "record-*.sock"))) if _live(p)]


def _private_folder(folder: str) -> None:
    """Create the folder 0700, or check that an existing one is ours and private."""
    try:
        os.mkdir(folder, 0o700)
    except FileExistsError:
        pass
    st = os.lstat(folder)
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid() or st.st_mode & 0o077:
        raise MarkError(f"{folder}: not a private folder of this user (mode {stat.S_IMODE(st.st_mode):o}); marks are off")


def _peer_uid(conn: socket.socket) -> int | None:
    opt = getattr(socket, "SO_PEERCRED", None)
    if opt is None:
        return None
    pid, uid, gid = struct.unpack("3i", conn.getsockopt(socket.SOL_SOCKET, opt, struct.calcsize("3i")))
    return uid


class MarkServer:
    """Accept marks on a private Unix socket in a thread; the recorder takes them from its loop."""

    def __init__(self, path: str | None = None, monotonic=time.monotonic_ns):
        self.path = path or default_socket_path()
        self._mono = monotonic
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    def start(self) -> tuple[bool, str]:
        """Listen; (False, why) when marks cannot be taken (the recording goes on without them)."""
        try:
            _private_folder(os.path.dirname(self.path))
            if os.path.exists(self.path):
                if _live(self.path):
                    return False, f"marks: another recorder is listening on {self.path}; this one takes no marks"
                os.unlink(self.path)  # left by a recorder that is gone
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            # bound and listening under a temporary name, then renamed into place: a client that
            # sees the socket can connect (bind alone makes the path appear before listen())
            tmp = f"{self.path}.{os.getpid()}.tmp"
            old = os.umask(0o177)
            try:
                sock.bind(tmp)
            finally:
                os.umask(old)
            try:
                os.chmod(tmp, 0o600)
                sock.listen(8)
                os.replace(tmp, self.path)
            except OSError:
                sock.close()
                if os.path.exists(tmp):
                    os.unlink(tmp)
                raise
            sock.settimeout(0.2)
        except (OSError, MarkError) as exc:
            return False, f"marks: {exc}"
        self._sock = sock
        self._thread = threading.Thread(target=self._serve, name="marks", daemon=True)
        self._thread.start()
        return True, f"marks: seatrial mark \"...\" reaches this recording ({self.path})"

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            with conn:
                conn.settimeout(2.0)
                self._handle(conn)

    def _handle(self, conn: socket.socket) -> None:
        received = self._mono()
        try:
            uid = _peer_uid(conn)
            if uid is not None and uid != os.getuid():
                return _reply(conn, {"ok": False, "error": "marks are only taken from the recording's own user"})
            data = b""
            while not data.endswith(b"\n") and len(data) <= MAX_LINE:
                chunk = conn.recv(MAX_LINE + 1 - len(data))
                if not chunk:
                    break
                data += chunk
            try:
                req = json.loads(data.decode("utf-8"))
                text = str(req.get("text", "")).strip()
                label = str(req.get("label") or "note").strip()
            except (ValueError, AttributeError):
                return _reply(conn, {"ok": False, "error": "not a mark (one JSON line with text and label)"})
            if not text and label == "note":
                return _reply(conn, {"ok": False, "error": "an empty mark"})
            mark = {"id": uuid.uuid4().hex[:8], "text": text, "label": label, "author": str(req.get("author") or ""),
                    "created_ns": int(req.get("created_ns") or 0), "mono_ns": received}
            self._queue.put(mark)
            _reply(conn, {"ok": True, "id": mark["id"]})
        except OSError:
            return  # the client went away: nothing to answer

    def take(self) -> list[dict]:
        """The marks received since the last call, oldest first."""
        out = []
        while True:
            try:
                out.append(self._queue.get_nowait())
            except queue.Empty:
                return out

    def close(self) -> None:
        self._stop.set()
        if self._sock is not None:
            self._sock.close()
            try:
                os.unlink(self.path)
            except OSError:
                pass
        if self._thread is not None:
            self._thread.join(timeout=1.0)


def _reply(conn: socket.socket, obj: dict) -> None:
    conn.sendall(json.dumps(obj).encode("utf-8") + b"\n")


def send_mark(text: str, label: str = "note", path: str | None = None, author: str | None = None,
              timeout: float = 3.0) -> dict:
    """Send a mark to the running recorder; its reply (``ok``, ``id``). MarkError when none answers."""
    if path is None:
        folder = socket_folder()
        live = running_recorders(folder) if os.path.isdir(folder) else []
        if not live:
            raise MarkError("no recorder is running (start `seatrial record` first)")
        if len(live) > 1:
            raise MarkError(f"{len(live)} recorders are running: choose one with --socket ({', '.join(live)})")
        path = live[0]
    if author is None:
        try:
            author = getpass.getuser()
        except Exception:  # no user name in this environment
            author = ""
    folder = os.path.dirname(path)
    try:
        st = os.lstat(folder)
    except FileNotFoundError:
        raise MarkError(f"{path}: no recorder is running (start `seatrial record` first)") from None
    if st.st_uid != os.getuid() or st.st_mode & 0o077:
        raise MarkError(f"{folder}: not a private folder of this user: not sending the mark there")
    req = {"text": text, "label": label, "author": author, "created_ns": time.time_ns()}
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(timeout)
    try:
        try:
            sock.connect(path)
        except (FileNotFoundError, ConnectionRefusedError):
            raise MarkError(f"{path}: no recorder is running (start `seatrial record` first)") from None
        sock.sendall(json.dumps(req).encode("utf-8") + b"\n")
        data = b""
        while not data.endswith(b"\n"):
            chunk = sock.recv(MAX_LINE)
            if not chunk:
                break
            data += chunk
    except socket.timeout:
        raise MarkError(f"{path}: the recorder did not answer") from None
    finally:
        sock.close()
    try:
        reply = json.loads(data.decode("utf-8"))
    except ValueError:
        raise MarkError(f"{path}: the recorder's answer is not understood") from None
    if not reply.get("ok"):
        raise MarkError(f"{path}: mark refused: {reply.get('error', 'no reason given')}")
    return reply


class KeyMarks:
    """The status line's mark key: ``m`` pressed in the recorder's terminal marks the moment.

    Reads the terminal ``fd`` in cbreak mode (no echo, no line buffering) in
    a thread and calls ``on_key()`` for each ``m``; ``close()`` restores the
    terminal. Other keys are ignored (Ctrl-C still stops the recording).
    """

    KEY = b"m"

    def __init__(self, fd: int, on_key):
        self.fd = fd
        self.on_key = on_key
        self._saved = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> bool:
        try:
            import termios
            import tty
        except ImportError:  # no terminals here (Windows): no key
            return False
        try:
            self._saved = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd)
        except (OSError, ValueError, termios.error):  # not a terminal: no key
            self._saved = None
            return False
        self._thread = threading.Thread(target=self._read, name="mark-key", daemon=True)
        self._thread.start()
        return True

    def _read(self) -> None:
        import select

        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.fd], [], [], 0.2)
                if not ready:
                    continue
                data = os.read(self.fd, 64)
            except OSError:
                return
            if not data:
                return
            for _ in range(data.count(self.KEY)):
                self.on_key()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        if self._saved is not None:
            import termios

            try:
                termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            except OSError:
                pass
            self._saved = None

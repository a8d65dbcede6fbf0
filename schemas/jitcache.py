"""Where numba keeps seatrial's compiled code: a folder keyed by the content of the code it compiles.

numba's own cache (``__pycache__`` beside each source file) is checked against
that one file's time stamp and size only. A compiled function that reads a
module-level constant of another module (Method 2's measurement kernels read
``nav.error_model.N_STATES``) is then loaded stale when only that other module
changed, and computes silently with the old shapes; an upgrade whose unchanged
files keep their time stamps does the same. So :func:`configure` points numba
at ``BASE/seatrial-<key>``, ``key`` a hash of numba's and Python's versions and
of every source file of the packages whose code numba compiles (``nav``,
``schemas``): any change to any of them is a new, empty cache, never a stale
one. ``BASE`` is ``$NUMBA_CACHE_DIR`` when set (the benchmarks point it at an
empty folder to measure a fresh install), else ``$XDG_CACHE_HOME/seatrial/numba``
(``~/.cache/seatrial/numba``). A folder that cannot be written makes numba fall
back to its own places. Called by ``nav`` and ``schemas`` before any of their
modules compiles; costs a few milliseconds (reading about 1 MB of source).

A cache entry that cannot be read (a truncated or garbled index or data file:
a disk that filled up, a copied home folder) makes numba raise from its
unpickler at the first call, every run, until someone finds the folder. Once
numba's caching module is imported, :func:`configure` has its loads treat
such an entry as missing, with one warning naming the file: the function is
compiled again and the entry rewritten. Folders of other keys (older code)
not written to for ``STALE_DAYS`` are removed when a new one is made.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import os
import pathlib
import shutil
import sys
import time
import warnings

_ROOT = pathlib.Path(__file__).resolve().parents[1]
_PACKAGES = ("nav", "schemas")
_configured: str | None = None
#: a cache folder of another key (older code) not written to for this long is removed when a new one is made
STALE_DAYS = 30


class CacheWarning(UserWarning):
    """numba's cache held an entry that could not be read: it is compiled again."""


def source_key() -> str:
    """A hash of numba's and Python's versions and of the compiled packages' source files (16 hex digits)."""
    h = hashlib.blake2b(digest_size=8)
    h.update(sys.version.encode())
    spec = importlib.util.find_spec("numba")  # numba's version without importing it: its dist-info's name
    if spec is not None and spec.origin:
        site = pathlib.Path(spec.origin).parents[1]
        h.update(" ".join(sorted(n for n in os.listdir(site) if n.startswith("numba-"))).encode())
    for package in _PACKAGES:
        for path in sorted((_ROOT / package).rglob("*.py")):
            h.update(str(path.relative_to(_ROOT)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()


def cache_dir() -> str:
    """The folder numba caches seatrial's compiled code in (see the module docstring)."""
    key = "seatrial-" + source_key()
    base = os.environ.get("NUMBA_CACHE_DIR")
    if base and os.path.basename(os.path.normpath(base)) == key:
        return base  # set by configure() in the process that started this one (warm-up, workers)
    if not base:
        xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        base = os.path.join(xdg, "seatrial", "numba")
    return os.path.join(base, key)


def configure() -> str:
    """Point numba's cache at :func:`cache_dir` (once a process); before or after numba is imported."""
    global _configured
    if _configured is None:
        _configured = cache_dir()
        os.environ["NUMBA_CACHE_DIR"] = _configured  # numba reads it on import; child processes inherit it
        if "numba" in sys.modules:
            import numba.core.config

            numba.core.config.CACHE_DIR = _configured
        _prune(_configured)
        if "numba.core.caching" in sys.modules:
            _guard(sys.modules["numba.core.caching"])
        else:
            sys.meta_path.insert(0, _AfterImport("numba.core.caching", _guard))
    return _configured


def _prune(folder: str) -> None:
    """A new cache folder: remove its siblings of other keys not written to for :data:`STALE_DAYS` days."""
    if os.path.isdir(folder):
        return
    base = os.path.dirname(folder)
    try:
        names = [n for n in os.listdir(base) if n.startswith("seatrial-")]
    except OSError:
        return
    old = time.time() - STALE_DAYS * 86400.0
    for name in names:
        path = os.path.join(base, name)
        try:
            newest = max([os.path.getmtime(path)] + [os.path.getmtime(os.path.join(path, n)) for n in os.listdir(path)])
        except OSError:
            continue
        if newest < old:
            shutil.rmtree(path, ignore_errors=True)


_said: set[str] = set()


def _unreadable(path: str, error: BaseException) -> None:
    if path in _said:  # an index is read at the load and again at the save that rewrites it
        return
    _said.add(path)
    warnings.warn(CacheWarning(f"{path}: numba's cache entry cannot be read ({type(error).__name__}: {error}); "
                               "compiling it again"), stacklevel=2)


def _guard(caching) -> None:
    """Have numba's cache take an entry it cannot read as missing (said once per file), not raise at every run."""
    files, cache = caching.IndexDataCacheFile, caching.Cache
    if getattr(files, "_seatrial_guarded", False):
        return
    load_index, load_data, load_overload = files._load_index, files._load_data, cache._load_overload

    def _load_index(self):
        try:
            return load_index(self)
        except Exception as e:  # truncated or garbled: as if empty, rewritten at the next save
            _unreadable(self._index_path, e)
            return {}

    def _load_data(self, name):
        try:
            return load_data(self, name)
        except OSError:
            raise  # numba's own case: a data file removed while the index names it
        except Exception as e:
            _unreadable(os.path.join(self._cache_path, name), e)
            return None

    def _load_overload(self, sig, target_context):
        try:
            return load_overload(self, sig, target_context)
        except Exception as e:  # read, but its machine code cannot be rebuilt
            _unreadable(self._cache_path, e)
            return None

    files._load_index, files._load_data, cache._load_overload = _load_index, _load_data, _load_overload
    files._seatrial_guarded = True


class _AfterImport:
    """A meta path finder that runs ``then(module)`` once ``name`` has been imported (then removes itself)."""

    def __init__(self, name: str, then):
        self.name, self.then = name, then

    def find_spec(self, fullname, path, target=None):
        if fullname != self.name:
            return None
        sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        exec_module, then = spec.loader.exec_module, self.then

        def exec_and_then(module):
            exec_module(module)
            then(module)

        spec.loader.exec_module = exec_and_then
        return spec

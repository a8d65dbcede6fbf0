"""numba's cache keyed by the compiled code's content (schemas.jitcache): a change to any source file of nav or
schemas, even one that only holds a constant another module's compiled code reads, is a new cache, never a stale one."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time

import schemas.jitcache as jitcache

ROOT = jitcache._ROOT


def test_nav_points_numba_at_the_keyed_folder():
    import nav  # noqa: F401 (configures on import)
    import numba.core.config

    assert numba.core.config.CACHE_DIR == jitcache.configure()
    assert os.path.basename(numba.core.config.CACHE_DIR) == "seatrial-" + jitcache.source_key()


def test_the_key_follows_every_source_file(tmp_path, monkeypatch):
    for package in jitcache._PACKAGES:
        shutil.copytree(ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(jitcache, "_ROOT", tmp_path)
    key = jitcache.source_key()
    assert key == jitcache.source_key()  # deterministic
    model = tmp_path / "nav" / "error_model.py"
    stat = model.stat()
    text = model.read_text()
    assert "N_STATES" in text
    model.write_text(text.replace("N_STATES", "N_STATES ", 1))  # the constant's file, not the kernels'
    os.utime(model, ns=(stat.st_atime_ns, stat.st_mtime_ns))  # same time stamp: numba's own check would miss it
    assert jitcache.source_key() != key
    model.write_text(text)
    assert jitcache.source_key() == key
    (tmp_path / "schemas" / "new_module.py").write_text("X = 1\n")
    assert jitcache.source_key() != key


def test_a_child_process_uses_the_same_folder(tmp_path):
    """The warm-up subprocess and batch workers inherit NUMBA_CACHE_DIR already keyed: they must not nest it."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "base"))
    env.pop("XDG_CACHE_HOME", None)
    code = ("import os, subprocess, sys, nav, numba.core.config as c; print(c.CACHE_DIR); sys.stdout.flush(); "
            "subprocess.run([sys.executable, '-c', 'import nav, numba.core.config as c; print(c.CACHE_DIR)'])")
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True, check=True)
    parent, child = out.stdout.split()
    assert parent == child == str(tmp_path / "base" / ("seatrial-" + jitcache.source_key()))


def test_without_numba_cache_dir_the_user_cache(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path / "xdg")
    out = subprocess.run([sys.executable, "-c", "import schemas.wire, numba.core.config as c; print(c.CACHE_DIR)"],
                         env=env, cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == str(tmp_path / "xdg" / "seatrial" / "numba" / ("seatrial-" + jitcache.source_key()))


_CACHED = "from numba import njit\n\n\n@njit(cache=True)\ndef add_one(x):\n    return x + 1\n"


def test_an_unreadable_cache_entry_is_compiled_again_with_one_line(tmp_path):
    """A truncated index or data file (a disk that filled up) is said once, naming it, then rewritten: no crash."""
    (tmp_path / "cached_mod.py").write_text(_CACHED)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "base"), PYTHONPATH=f"{ROOT}{os.pathsep}{tmp_path}")
    code = "import schemas, cached_mod; print(cached_mod.add_one(41))"

    def run():
        out = subprocess.run([sys.executable, "-c", code], env=env, cwd=tmp_path, capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        assert out.stdout.strip() == "42"
        return out.stderr

    assert "cannot be read" not in run()  # compiled and cached
    entries = sorted((tmp_path / "base").rglob("cached_mod.add_one*.nb*"))
    assert {p.suffix for p in entries} == {".nbi", ".nbc"}
    for p in entries:
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    said = [line for line in run().splitlines() if "cannot be read" in line]
    assert len(said) == 1 and ".nbi" in said[0] and "UnpicklingError" in said[0], said  # the index fails first
    assert "cannot be read" not in run()  # rewritten at the compile: loaded again without a word


def test_old_cache_folders_go_when_a_new_one_is_made(tmp_path):
    old, recent = tmp_path / "seatrial-0000000000000000", tmp_path / "seatrial-1111111111111111"
    for folder in (old, recent):
        (folder / "nav_x").mkdir(parents=True)
    stale = time.time() - (jitcache.STALE_DAYS + 1) * 86400.0
    for path in (old, old / "nav_x"):
        os.utime(path, (stale, stale))
    (tmp_path / "other").mkdir()  # not seatrial's: never touched
    os.utime(tmp_path / "other", (stale, stale))
    jitcache._prune(str(recent))  # exists: nothing is pruned
    assert old.exists()
    jitcache._prune(str(tmp_path / "seatrial-2222222222222222"))
    assert not old.exists() and recent.exists() and (tmp_path / "other").exists()

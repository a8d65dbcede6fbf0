"""Presets: named configurations of both methods, as data (``nav/presets/*.toml``).

    load_preset("paper") -> {"method1": {...}, "method2": {...}}
    preset_names() -> ["aided", "default", "paper"]

A preset file has a ``description``, an optional ``extends`` (another
preset, whose tables it is merged over) and the tables ``[method1]`` and
``[method2]``, whose keys are those of :data:`nav.method1.DEFAULTS` and
``nav.method2.Method2Config`` (docs/nav.md, docs/method2.md). The methods
check the keys and values when they run; :func:`load_preset` checks only
that the tables are tables.

- ``paper``: both methods as the paper ran them (section 2 read literally;
  Method 2 with Table 2's noise, the DVL misalignment fixed at 2.6 deg, no
  heading aid).
- ``default``: our best unaided configuration (the methods' own defaults).
- ``aided``: ``default`` with the gyrocompass heading aid for Method 2.
"""

from __future__ import annotations

import pathlib
import tomllib

PRESET_DIR = pathlib.Path(__file__).with_name("presets")
METHOD_TABLES = ("method1", "method2")


class PresetError(ValueError):
    """An unknown preset or a preset file that is not a valid one."""


def preset_names() -> list[str]:
    """The built-in presets, sorted."""
    return sorted(p.stem for p in PRESET_DIR.glob("*.toml"))


def _read(name: str) -> dict:
    path = PRESET_DIR / f"{name}.toml"
    if not path.is_file():
        raise PresetError(f"unknown preset {name!r} (known: {', '.join(preset_names())})")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise PresetError(f"{path}: not valid TOML ({exc})") from None
    unknown = sorted(set(data) - {"description", "extends", *METHOD_TABLES})
    if unknown:
        raise PresetError(f"{path}: unknown key {unknown[0]!r} (known: description, extends, method1, method2)")
    for table in METHOD_TABLES:
        if not isinstance(data.get(table, {}), dict):
            raise PresetError(f"{path}: {table} must be a table")
    return data


def load_preset(name: str) -> dict[str, dict]:
    """The preset's config per method, ``{"method1": {...}, "method2": {...}}`` (fresh dicts)."""
    chain: list[dict] = []
    seen: list[str] = []
    current: str | None = name
    while current is not None:
        if current in seen:
            raise PresetError(f"preset {name!r}: 'extends' loops ({' -> '.join([*seen, current])})")
        seen.append(current)
        data = _read(current)
        chain.append(data)
        current = data.get("extends")
    out: dict[str, dict] = {table: {} for table in METHOD_TABLES}
    for data in reversed(chain):
        for table in METHOD_TABLES:
            out[table].update(data.get(table, {}))
    return out


__all__ = ["PRESET_DIR", "PresetError", "load_preset", "preset_names"]

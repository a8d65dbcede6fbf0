"""The dataset card: what a receiver needs to know about a trial, stored in the file.

    read_card(path) -> dict                  # {} when the dataset has none
    set_value(card, "vessel.length_m", "50") # parsed and checked, CardError if bad
    merge(card, mapping)                     # a card.toml's tables, checked
    missing(card, dataset_info) -> list[(key, why)]
    write_card(path, card)                   # atomically (schemas.rewrite), nothing else changed
    flatten(card) -> {"vessel.name": ..., "devices.imu.make": ...}

The card is the metadata record ``seatrial.card``; each top-level key is one
value, JSON-encoded (strings too, so "2" stays a string). Its keys:

``description``; ``vessel.name``, ``vessel.length_m`` (m), ``vessel.type``;
``devices.<device>.make|model|serial|firmware`` (the device names of the
trial config); ``mounting.description`` (where each device sits) and
``mounting.method`` (how the lever arms and misalignments were measured);
``area``; ``date`` (ISO 8601, ``2020-10-28`` or a range
``2020-10-28/2020-10-29``); ``sea_state`` (Douglas 0-9, or text); ``operator``;
``contact``; ``licence`` (an SPDX licence expression, e.g. ``CC-BY-4.0``).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import re
from typing import TYPE_CHECKING, Any

from schemas.dataset import DatasetReader

if TYPE_CHECKING:  # the writer's modules only where a card is written (reading a trial never needs them)
    from schemas.rewrite import RewriteResult

CARD_METADATA = "seatrial.card"
CARD_VERSION = 1

#: the fixed keys: dotted name -> what a receiver learns from it
FIELDS = {
    "description": "what the trial was for and what happened",
    "vessel.name": "the vessel's name",
    "vessel.length_m": "the vessel's length overall, m",
    "vessel.type": "the vessel's type (e.g. training ship, survey launch)",
    "mounting.description": "where each device is mounted",
    "mounting.method": "how the lever arms and misalignments were measured",
    "area": "the sea area",
    "date": "the date of the trial (ISO 8601)",
    "sea_state": "the sea state (Douglas 0-9, or words)",
    "operator": "who ran the trial",
    "contact": "whom to ask about the data",
    "licence": "the licence, an SPDX expression (e.g. CC-BY-4.0)",
}
DEVICE_FIELDS = ("make", "model", "serial", "firmware")
_DEVICE_KEY = re.compile(r"^devices\.([A-Za-z0-9_-]+)\.(" + "|".join(DEVICE_FIELDS) + r")$")

#: SPDX ids common for data and code; an id outside this list but of SPDX form is accepted and flagged by --check
COMMON_LICENCES = {
    "CC0-1.0", "CC-BY-4.0", "CC-BY-SA-4.0", "CC-BY-NC-4.0", "CC-BY-NC-SA-4.0", "CC-BY-ND-4.0", "CC-BY-NC-ND-4.0",
    "CC-BY-3.0", "CC-BY-SA-3.0", "ODbL-1.0", "ODC-By-1.0", "PDDL-1.0", "CDLA-Permissive-2.0", "CDLA-Sharing-1.0",
    "OGL-UK-3.0", "DL-DE-BY-2.0", "etalab-2.0", "MIT", "Apache-2.0", "BSD-3-Clause", "BSD-2-Clause", "GPL-3.0-only",
    "GPL-3.0-or-later", "LGPL-3.0-or-later", "MPL-2.0", "Unlicense",
}
_SPDX_ID = r"(?:LicenseRef-[A-Za-z0-9.-]+|[A-Za-z0-9][A-Za-z0-9.-]*\+?)"
_SPDX_EXPR = re.compile(rf"^\(?\s*{_SPDX_ID}(?:\s+WITH\s+[A-Za-z0-9.-]+)?\s*\)?"
                        rf"(?:\s+(?:AND|OR)\s+\(?\s*{_SPDX_ID}(?:\s+WITH\s+[A-Za-z0-9.-]+)?\s*\)?)*$")


class CardError(ValueError):
    """A card key or value is not valid (unknown key, bad number, date or licence)."""


def known_key(key: str) -> bool:
    return key in FIELDS or bool(_DEVICE_KEY.match(key))


def parse_value(key: str, text: Any) -> Any:
    """A value for ``key`` from text (or a TOML value), checked; CardError with one line if bad."""
    if not known_key(key):
        raise CardError(f"unknown card key {key!r} (keys: {', '.join(FIELDS)}, devices.<device>.{{{','.join(DEVICE_FIELDS)}}})")
    if isinstance(text, (_dt.date, _dt.datetime)):
        text = text.isoformat()
    if key == "vessel.length_m":
        try:
            v = float(text)
        except (TypeError, ValueError):
            raise CardError(f"vessel.length_m {text!r} is not a number of metres") from None
        if not (0 < v < 1000):
            raise CardError(f"vessel.length_m {v:g} is not a vessel length in metres")
        return v
    if not isinstance(text, (str, int, float)) or isinstance(text, bool):
        raise CardError(f"{key}: give text, not {type(text).__name__}")
    v = str(text).strip()
    if not v:
        raise CardError(f"{key}: empty value (use --unset {key} to remove it)")
    if key == "date":
        for part in v.split("/"):
            try:
                _dt.datetime.fromisoformat(part.replace("Z", "+00:00"))
            except ValueError:
                raise CardError(f"date {v!r}: give an ISO 8601 date (2020-10-28) or range (2020-10-28/2020-10-29)") from None
    elif key == "licence":
        if not _SPDX_EXPR.match(v):
            raise CardError(f"licence {v!r} is not an SPDX licence expression (e.g. CC-BY-4.0, CC0-1.0, ODbL-1.0)")
    elif key == "sea_state" and v.isdigit() and not 0 <= int(v) <= 9:
        raise CardError(f"sea_state {v}: the Douglas scale runs from 0 to 9")
    return v


def flatten(card: dict) -> dict[str, Any]:
    """Dotted keys -> values."""
    out: dict[str, Any] = {}

    def walk(prefix, obj):
        if isinstance(obj, dict):
            for k, v in obj.items():
                walk(f"{prefix}.{k}" if prefix else k, v)
        else:
            out[prefix] = obj

    walk("", {k: v for k, v in card.items() if k != "card_version"})
    order = list(FIELDS)
    devices_at = order.index("vessel.type") + 0.5

    def rank(key):
        return (order.index(key) if key in order else devices_at if key.startswith("devices.") else len(order), key)

    return {k: out[k] for k in sorted(out, key=rank)}


def set_value(card: dict, key: str, value: Any) -> None:
    """Set one dotted key (parsed and checked)."""
    v = parse_value(key, value)
    parts = key.split(".")
    node = card
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = v


def unset(card: dict, key: str) -> None:
    parts = key.split(".")
    node = card
    for p in parts[:-1]:
        node = node.get(p)
        if not isinstance(node, dict):
            return
    node.pop(parts[-1], None)
    # drop tables left empty
    for i in range(len(parts) - 1, 0, -1):
        node = card
        for p in parts[: i - 1]:
            node = node[p]
        if node.get(parts[i - 1]) == {}:
            del node[parts[i - 1]]


def merge(card: dict, mapping: dict, where: str = "card") -> None:
    """Set every key of a (TOML-shaped) mapping, checked; CardError names the key."""
    for key, value in flatten(mapping).items():
        try:
            set_value(card, key, value)
        except CardError as exc:
            raise CardError(f"{where}: {exc}") from None


def read_card(path) -> dict:
    """The dataset's card ({} when it has none); of a rotated set (:mod:`schemas.dataset_set`, checked for
    continuity), the card of its first member in time order that has one, as ``nav.dataset.load`` gives it."""
    from schemas import dataset_set

    path = dataset_set.single(path)
    if dataset_set.is_set(path):
        for member in dataset_set.DatasetSet.open(path, say_gaps=False).paths:
            card = read_card(member)
            if card:
                return card
        return {}
    raw = DatasetReader(path).metadata().get(CARD_METADATA)
    return decode(raw) if raw else {}


def decode(raw: dict[str, str]) -> dict:
    out = {}
    for k, v in raw.items():
        try:
            out[k] = json.loads(v)
        except (json.JSONDecodeError, TypeError):
            out[k] = v
    return out


def write_card(path: str | os.PathLike, card: dict) -> RewriteResult:
    """Store the card in the dataset (atomically; every other record unchanged)."""
    record = {k: json.dumps(v, sort_keys=True) for k, v in card.items() if k != "card_version"}
    record["card_version"] = json.dumps(CARD_VERSION)
    from schemas.rewrite import rewrite

    return rewrite(path, metadata={CARD_METADATA: record})


def seed_from_dataset(card: dict, info: dict) -> list[str]:
    """Fill empty keys from the ``seatrial.dataset`` record (vessel name and length, device models); the keys set."""
    seeded = []
    vessel = info.get("vessel") if isinstance(info.get("vessel"), dict) else {}
    for k, src in (("vessel.name", "name"), ("vessel.length_m", "length_m")):
        if k not in flatten(card) and vessel.get(src) not in (None, ""):
            try:
                set_value(card, k, vessel[src])
                seeded.append(k)
            except CardError:
                pass
    sensors = info.get("sensors") if isinstance(info.get("sensors"), dict) else {}
    for name, s in sensors.items():
        key = f"devices.{name}.model"
        if isinstance(s, dict) and s.get("model") and known_key(key) and key not in flatten(card):
            set_value(card, key, s["model"])
            seeded.append(key)
    return seeded


def missing(card: dict, info: dict | None = None) -> list[tuple[str, str]]:
    """What a receiver would miss: (key, why) for every empty key, device detail and doubtful licence."""
    flat = flatten(card)
    out = [(k, why) for k, why in FIELDS.items() if k not in flat]
    devices = dict(card.get("devices") or {})
    names = list(devices)
    sensors = (info or {}).get("sensors")
    if isinstance(sensors, dict):
        names += [n for n in sensors if n not in names]
    if not names:
        out.append(("devices", "no device is described (devices.<device>.make, model, serial, firmware)"))
    for name in names:
        for f in DEVICE_FIELDS:
            if not (devices.get(name) or {}).get(f):
                out.append((f"devices.{name}.{f}", f"the {f} of {name}"))
    if info is not None and not info.get("mounting"):
        out.append(("mounting (seatrial.dataset)", "the devices' lever arms and misalignments (the trial config's mounting)"))
    lic = flat.get("licence")
    if lic:
        tokens = [t for t in re.split(r"[\s()]+", lic) if t]
        ids = [t for i, t in enumerate(tokens) if t not in ("AND", "OR", "WITH") and (i == 0 or tokens[i - 1] != "WITH")]
        odd = [i for i in ids if i not in COMMON_LICENCES and not i.startswith("LicenseRef-")]
        if odd:
            out.append(("licence", f"{', '.join(odd)} is not one of the common SPDX ids seatrial knows: check it"))
    return out

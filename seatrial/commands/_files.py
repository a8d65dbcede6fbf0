"""What every command that writes files shares: one ``--overwrite`` flag and one refusal.

A command never replaces an existing file (or writes into a folder that
holds files) unless given ``--overwrite``; the refusal is one line naming
the file, before any work is done. ``--force`` stays an alias where it was
the old name (export, import).
"""

from __future__ import annotations

import argparse
from pathlib import Path


class OutputExistsError(Exception):
    """An output exists and --overwrite was not given."""


def add_overwrite(parser: argparse.ArgumentParser, *aliases: str, what: str = "an existing output file") -> None:
    """The one flag: ``--overwrite`` (and old names as aliases)."""
    parser.add_argument("--overwrite", *aliases, dest="overwrite", action="store_true",
                        help=f"replace {what} (default: refuse)")


def refuse_file(path, overwrite: bool) -> None:
    """Refuse an existing file (or link) unless overwrite."""
    p = Path(path)
    if (p.exists() or p.is_symlink()) and not p.is_dir() and not overwrite:
        raise OutputExistsError(f"{p}: already exists; choose another name (or --overwrite)")  # as `record` says it


def refuse_folder(path, overwrite: bool, names: tuple[str, ...] | None = None) -> None:
    """Refuse a folder that holds files (or, given names, any of those entries) unless overwrite."""
    p = Path(path)
    if overwrite or not p.is_dir():
        return
    if names is None:
        if any(p.iterdir()):
            raise OutputExistsError(f"{p}: folder is not empty; choose another (or --overwrite to write into it)")
        return
    there = [n for n in names if (p / n).exists() or (p / n).is_symlink()]
    if there:
        raise OutputExistsError(f"{p}: already holds {', '.join(there)}; choose another folder (or --overwrite)")

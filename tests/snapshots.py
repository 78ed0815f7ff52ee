"""Byte snapshots of folders, for the tests that check a command changed nothing."""

from __future__ import annotations

from pathlib import Path


def snapshot(folder: Path) -> dict[str, bytes | str]:
    """Every entry below ``folder`` by relative path: file bytes, a link's target, a
    folder's marker (so an added empty folder or a changed link shows too); {} for a
    folder that does not exist."""
    folder = Path(folder)
    if not folder.exists() and not folder.is_symlink():
        return {}
    out: dict[str, bytes | str] = {}
    for path in sorted(folder.rglob("*")):
        key = path.relative_to(folder).as_posix()
        if path.is_symlink():
            out[key] = f"-> {path.readlink()}"
        elif path.is_file():
            out[key] = path.read_bytes()
        else:
            out[key] = "<dir>"
    return out

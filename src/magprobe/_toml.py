"""Reading and writing the TOML files of magprobe (one table per file, SI values)."""

from __future__ import annotations

import tomllib
from pathlib import Path


def write_table(path, table: str, data: dict, header: str = "") -> Path:
    """Write ``data`` as the TOML table ``[table]`` into ``path`` (with comment lines)."""
    import tomli_w
    path = Path(path)
    path.write_text(header + tomli_w.dumps({table: data}))
    return path


def read_table(path, table: str) -> dict:
    """Read the table ``[table]`` of a TOML file (or its top-level keys when absent).

    Raises ``ValueError`` naming the path when the file is missing or not valid TOML.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"path: expected an existing TOML file, got {str(path)!r}")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"path: {path} is not valid TOML ({exc})") from exc
    return data.get(table, data)

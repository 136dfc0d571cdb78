"""Reading a TOML input file (scene, material) with errors that name the file."""

from __future__ import annotations

import tomllib
from pathlib import Path

__all__ = ["read_toml"]


def read_toml(path: Path, error: type[Exception], what: str) -> dict:
    """The parsed TOML document of ``path``.

    Raises ``error`` with "{what} file not found: {path}" for a missing file and
    "{path}: not valid TOML: ..." for a file that is not TOML.
    """
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise error(f"{what} file not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None

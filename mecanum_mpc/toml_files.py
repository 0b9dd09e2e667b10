"""Reading the toolkit's TOML files (scenarios, platforms, floors) with one error discipline.

A file is named either by the name of a shipped file in a folder of the package or by a path;
every problem is one ``ValueError`` that names the file, before anything is built from it.
"""

from __future__ import annotations

import enum
import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any


class KeyProblem(enum.Enum):
    """What :func:`check_keys` found wrong with a key."""

    UNKNOWN = "unknown"
    MISSING = "missing"


KeyErrorFactory = Callable[[KeyProblem, str, str], Exception]
"""``error(problem, dotted_key, detail)``: the exception :func:`check_keys` raises; ``detail``
is the text to append (the allowed keys, or a hint where a missing key went)."""


def key_error(problem: KeyProblem, key: str, detail: str) -> ValueError:
    """The scenario and platform files' wording: ``unknown key 'body.mas' (allowed here:
    ...)``, ``missing key 'body.mass_kg'``."""
    return ValueError(f"{problem.value} key '{key}'{detail}")


def check_keys(
    table: Mapping[str, object],
    required: tuple[str, ...],
    optional: tuple[str, ...] = (),
    where: str = "",
    *,
    error: KeyErrorFactory = key_error,
    missing_hint: Callable[[Mapping[str, object], str], str] | None = None,
) -> None:
    """Refuse a key of ``table`` that is neither ``required`` nor ``optional`` (first), then a
    ``required`` key it lacks; ``where`` is the table's dotted name in the file ("" for the
    top). ``missing_hint(table, key)`` may say where a missing key went instead."""
    prefix = f"{where}." if where else ""
    allowed = required + optional
    for key in table:
        if key not in allowed:
            raise error(
                KeyProblem.UNKNOWN, f"{prefix}{key}", f" (allowed here: {', '.join(allowed)})"
            )
    for key in required:
        if key not in table:
            hint = "" if missing_hint is None else missing_hint(table, key)
            raise error(KeyProblem.MISSING, f"{prefix}{key}", hint)


def resolve_file(
    name_or_path: str | Path, folder: Path, kind: str, shipped: Callable[[], list[str]]
) -> Path:
    """The path of ``NAME`` (``folder/NAME.toml``) or of ``FILE.toml``.

    A ``Path``, or text ending in ``.toml`` or holding a ``/``, is a path; anything else a
    shipped name, refused with the list of ``shipped()`` names when there is no such file.
    """
    text = str(name_or_path)
    if isinstance(name_or_path, Path) or text.endswith(".toml") or "/" in text:
        return Path(name_or_path)
    path = folder / f"{text}.toml"
    if not path.is_file():
        names = ", ".join(shipped()) or f"none found in {folder}"
        raise ValueError(
            f"unknown {kind} {text!r}; shipped {kind}s: {names} (or give a .toml path)"
        )
    return path


def read_toml(path: Path, kind: str) -> dict[str, Any]:
    """The tables of a TOML file; ``ValueError`` naming the file when it is missing, unreadable
    or not valid TOML."""
    if not path.is_file():
        raise ValueError(f"{path}: no such {kind} file")
    try:
        with path.open("rb") as handle:
            return tomllib.load(handle)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from exc
    except OSError as exc:
        raise ValueError(f"{path}: cannot read: {exc}") from exc

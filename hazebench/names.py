"""One rule for every name that becomes part of a path.

Protocol names and split names, the name of a set of published pairs (``--set-name``), and the
default results folder made of a model's name, a protocol's, a split's and ``--set`` values all
end up in file names (``leaderboards/NAME.csv``, ``results/MODEL_PROTOCOL_SPLIT``, ``SPLIT/``
in a dataset). Such a name is a *safe name*: 1 to :data:`MAX_NAME` characters of ASCII letters,
digits and ``. _ - + =``, starting with a letter or a digit. So it holds no path separator, no
``..`` of its own, no newline or other control character, and fits every file system's name
length. It is checked where the name is read (a protocol file, a command-line option), so that a
bad one is refused in one line before any work; :func:`inside` checks, after the join, that a
path lies in the folder it was meant for.
"""

from __future__ import annotations

import re
from pathlib import Path

__all__ = ["MAX_NAME", "SAFE_CHARACTERS", "UnsafeNameError", "check_name", "is_safe_name", "slug", "inside"]

MAX_NAME = 100
SAFE_CHARACTERS = "ASCII letters, digits and . _ - + =, starting with a letter or a digit"
_SAFE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+=-]*")
_UNSAFE_RUN = re.compile(r"[^A-Za-z0-9._+=-]+")


class UnsafeNameError(ValueError):
    """A name that would not stay one file name inside its folder."""


def is_safe_name(value: object, max_len: int = MAX_NAME) -> bool:
    return isinstance(value, str) and len(value) <= max_len and _SAFE.fullmatch(value) is not None


def check_name(value: object, what: str, *, max_len: int = MAX_NAME, hint: str = "") -> str:
    """``value`` if it is a safe name; otherwise :class:`UnsafeNameError` saying what ``what``
    must be (``repr`` shows a newline or a control character as an escape, so the message stays
    one line)."""
    if is_safe_name(value, max_len):
        return value
    shown = repr(value)
    if isinstance(value, str) and len(value) > 60:
        shown = repr(value[:60]) + "..."
    why = (f"it has {len(value)} characters, more than {max_len}" if isinstance(value, str) and len(value) > max_len
           else f"use 1 to {max_len} {SAFE_CHARACTERS}")
    raise UnsafeNameError(f"{what} {shown} is not a safe name ({why}): it becomes part of a file name{hint}")


def slug(value: str, *, fallback: str = "unnamed") -> str:
    """A safe name made from ``value`` (a folder's own name, say): each run of other characters
    becomes ``-``, leading characters other than letters and digits are dropped, and the result
    is cut to :data:`MAX_NAME`."""
    s = _UNSAFE_RUN.sub("-", value)
    s = re.sub(r"^[^A-Za-z0-9]+", "", s)[:MAX_NAME]
    return s if s else fallback


def inside(folder: str | Path, *parts: str) -> Path:
    """``folder / part / ...``, checked to lie inside ``folder`` once both are resolved (symbolic
    links followed): :class:`UnsafeNameError` otherwise."""
    base = Path(folder)
    path = base.joinpath(*parts)
    if not path.resolve().is_relative_to(base.resolve()):
        raise UnsafeNameError(f"{'/'.join(parts)!r} would lie outside {base}")
    return path

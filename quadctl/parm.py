"""ArduPilot parameter files (``.parm``): ``NAME VALUE`` a line, ``#`` comments.

The format MAVProxy's ``param save``/``param load`` use; Mission Planner writes
``NAME,VALUE``, which is read too. A malformed line is an error naming the file and line.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

NAME = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")  # MAVLink param ids are at most 16 characters


class ParmError(ValueError):
    """A parameter file that cannot be read; the message names file and line."""


def parse_parm(text: str, source: str) -> dict[str, float]:
    """Parameters in file order; a name given twice keeps its last value, as ArduPilot would."""
    params: dict[str, float] = {}
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        fields = line.replace(",", " ").split()
        if len(fields) != 2 or not NAME.match(fields[0]):
            raise ParmError(f"{source}:{number}: expected NAME VALUE, got {raw.strip()!r}")
        try:
            value = float(fields[1])
        except ValueError:
            raise ParmError(
                f"{source}:{number}: {fields[0]}: not a number: {fields[1]!r}"
            ) from None
        if not math.isfinite(value):
            raise ParmError(f"{source}:{number}: {fields[0]}: must be finite, got {fields[1]!r}")
        params[fields[0]] = value
    return params


def load_parm(path: str | Path) -> dict[str, float]:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ParmError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    return parse_parm(text, str(p))

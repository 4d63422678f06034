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


def _read(p: Path) -> str:
    try:
        return p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ParmError(f"{p}: cannot read: {exc.strerror or exc}") from exc


def load_parm(path: str | Path) -> dict[str, float]:
    p = Path(path)
    return parse_parm(_read(p), str(p))


# MAV_PARAM_TYPE (common.xml): what a QGroundControl .params line's last column holds.
MAV_PARAM_TYPE_REAL32 = 9
MAV_PARAM_TYPE_INT32 = 6
QGC_PARAM_TYPES = {1, 2, 3, 4, 5, 6, 7, 8, 9}


def parse_qgc_params(text: str, source: str) -> dict[str, tuple[float, int]]:
    """A QGroundControl parameter file (PX4's ``.params``), which QGC's "Load from file"
    and MAVProxy's ``param load`` read: ``# comments``, then a line a parameter,
    tab-separated ``vehicle-id component-id NAME VALUE MAV_PARAM_TYPE``. Values with
    their types in file order; a malformed line is an error naming file and line."""
    params: dict[str, tuple[float, int]] = {}
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.split("\t")
        if len(fields) != 5 or not NAME.match(fields[2]):
            raise ParmError(
                f"{source}:{number}: expected VEHICLE<TAB>COMPONENT<TAB>NAME<TAB>VALUE<TAB>TYPE, "
                f"got {raw.strip()!r}"
            )
        name, value_text, type_text = fields[2], fields[3], fields[4]
        try:
            ptype = int(type_text)
        except ValueError:
            ptype = -1
        if ptype not in QGC_PARAM_TYPES:
            raise ParmError(f"{source}:{number}: {name}: MAV_PARAM_TYPE {type_text!r} not in 1..9")
        try:
            value = float(value_text)
        except ValueError:
            raise ParmError(f"{source}:{number}: {name}: not a number: {value_text!r}") from None
        if not math.isfinite(value):
            raise ParmError(f"{source}:{number}: {name}: must be finite, got {value_text!r}")
        if ptype != MAV_PARAM_TYPE_REAL32 and value != int(value):
            raise ParmError(
                f"{source}:{number}: {name}: type {ptype} is an integer, got {value_text}"
            )
        params[name] = (value, ptype)
    return params


def load_param_file(path: str | Path) -> dict[str, tuple[float, int]]:
    """A ``.parm`` (ArduPilot; every value sent as REAL32, as MAVProxy does: ArduPilot casts
    it to the parameter's own type) or a ``.params`` (QGroundControl, PX4) file, as
    name → (value, MAV_PARAM_TYPE)."""
    p = Path(path)
    if p.suffix != ".params":
        return {k: (v, MAV_PARAM_TYPE_REAL32) for k, v in load_parm(p).items()}
    return parse_qgc_params(_read(p), str(p))

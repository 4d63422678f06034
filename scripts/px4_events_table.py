"""Regenerate quadctl/mavlink/px4_events_1.15.json from a PX4 build's event metadata.

    .venv/bin/python scripts/px4_events_table.py [PX4_BUILD_DIR]

PX4_BUILD_DIR defaults to QUADCTL_PX4_SITL (its ``etc/extras/all_events.json.xz``). The
table keeps what formats an event's text: per 32-bit id (component << 24 | sub id) its name,
message and argument types, and the enums those arguments use. Descriptions are left out
(they are long, and the daemon reports the message).
"""

from __future__ import annotations

import json
import lzma
import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
OUT = REPO / "quadctl" / "mavlink" / "px4_events_1.15.json"


def build(metadata: dict) -> dict:
    events, by_name, enums = {}, {}, {}
    for cid, component in metadata["components"].items():
        for name, enum in component.get("enums", {}).items():
            enums[name] = {
                "type": enum["type"],
                "bitfield": bool(enum.get("is_bitfield")),
                "entries": {k: e.get("description", e["name"]) for k, e in enum["entries"].items()},
            }
        for group in component["event_groups"].values():
            for sub_id, event in group["events"].items():
                full = int(cid) << 24 | int(sub_id)
                events[str(full)] = {
                    "name": event["name"],
                    "message": event["message"],
                    "args": [a["type"] for a in event.get("arguments", [])],
                }
                by_name[event["name"]] = full
    return {"events": events, "by_name": by_name, "enums": enums}


def main() -> int:
    build_dir = Path(sys.argv[1] if len(sys.argv) > 1 else os.environ.get("QUADCTL_PX4_SITL", ""))
    source = build_dir / "etc" / "extras" / "all_events.json.xz"
    if not source.is_file():
        print(f"no {source}: give a PX4 build directory (or set QUADCTL_PX4_SITL)", file=sys.stderr)
        return 2
    with lzma.open(source) as f:
        table = build(json.loads(f.read()))
    OUT.write_text(json.dumps(table, indent=0, sort_keys=True) + "\n")
    print(f"{OUT}: {len(table['events'])} events from {source}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Draw the shipped Foxglove layout (config/foxglove/quadctl-flight.json) as the panels it
arranges: each panel where the layout's split tree puts it, with its kind and what it shows.

Usage: .venv/bin/python scripts/draw_foxglove_layout.py [--out docs/pages/img/foxglove_layout.png]

The figure is made from the layout file itself, so it cannot drift from what a user imports.
"""

from __future__ import annotations

import argparse
import json
import textwrap
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
LAYOUT = REPO / "config" / "foxglove" / "quadctl-flight.json"


def boxes(
    node: Any, x: float, y: float, w: float, h: float
) -> list[tuple[str, float, float, float, float]]:
    """(panel id, x, y, width, height) of every leaf of Foxglove's mosaic split tree."""
    if isinstance(node, str):
        return [(node, x, y, w, h)]
    share = node.get("splitPercentage", 50) / 100
    if node["direction"] == "row":
        return boxes(node["first"], x, y, w * share, h) + boxes(
            node["second"], x + w * share, y, w * (1 - share), h
        )
    return boxes(node["first"], x, y + h * (1 - share), w, h * share) + boxes(
        node["second"], x, y, w, h * (1 - share)
    )


def describe(panel_id: str, config: dict[str, Any]) -> tuple[str, str]:
    kind, _, name = panel_id.partition("!")
    if kind == "Plot":
        labels = [p.get("label") or p["value"] for p in config.get("paths", [])]
        topics = sorted({p["value"].split(".")[0] + "." + p["value"].split(".")[1].split("[")[0]
                         for p in config.get("paths", [])})  # fmt: skip
        return f"Plot: {name}", textwrap.fill(", ".join(labels), 52) + "\n" + "\n".join(topics)
    if kind == "3D":
        return "3D", f"follows {config.get('followTf')}\nframes world, base_link, reference (/tf)"
    if kind == "RosOut":
        title = config.get("foxglovePanelTitle", "Log")
        return title, f"Log panel on {config.get('topicToRender')}"
    return panel_id, ""


def main() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(REPO / "docs" / "pages" / "img" / "foxglove_layout.png"))
    args = ap.parse_args()
    doc = json.loads(LAYOUT.read_text())
    fig, ax = plt.subplots(figsize=(12, 6.5))
    for panel_id, x, y, w, h in boxes(doc["layout"], 0.0, 0.0, 1.0, 1.0):
        title, detail = describe(panel_id, doc["configById"].get(panel_id, {}))
        ax.add_patch(
            Rectangle((x + 0.004, y + 0.006), w - 0.008, h - 0.012,
                      facecolor="#f3f5f9", edgecolor="#44546a", linewidth=1.2)
        )  # fmt: skip
        ax.text(x + 0.012, y + h - 0.03, title, fontsize=10, weight="bold", va="top")
        ax.text(x + 0.012, y + h - 0.075, detail, fontsize=7.5, va="top", family="monospace")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.axis("off")
    ax.set_title(f"Foxglove layout {LAYOUT.relative_to(REPO)} (Layouts → Import from file)")
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(args.out)


if __name__ == "__main__":
    main()

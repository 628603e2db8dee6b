"""Markdown tables of ``docs/speed_heldout.py`` runs side by side: per family and overall, solved, false successes,
median / p95 / max, the median time split, and the slowest tenth's problems and where their time went.

    .venv/bin/python docs/speed_tables.py before=docs/speed_before_generated.json after=docs/speed_after_generated.json
"""

from __future__ import annotations

import json
import re
import sys

SPLIT = ("seed", "optimise", "verify", "timing")


def family(folder: str) -> str:
    """``box_panda-n30-seed2026`` -> ``box``; a shipped family folder -> its name less ``_panda``."""
    return re.sub(r"-n\d+-seed\d+$", "", folder).replace("_panda", "")


def rows(runs: dict[str, dict]) -> list[str]:
    head = "| run | family | solved / valid | false successes | median s | p95 s | max s | "
    head += "seed / optimise / verify / timing, median s |"
    lines = [head, "|" + " --- |" * 8]
    for name, out in runs.items():
        for folder, s in out["summary"].items():
            if not s["valid"]:  # every goal counted apart (the rig's goals nearer than 5 mm to a true surface)
                apart = f"0 / 0 ({s['problems']} counted apart)"
                lines.append(f"| {name} | {family(folder)} | {apart} | - | - | - | - | - |")
                continue
            split = " / ".join(f"{s['split_median_s'][k]:.3f}" for k in SPLIT)
            cells = [name, family(folder), f"{s['solved']} / {s['valid']}", str(s["false_successes"])]
            cells += [f"{s['time_median_s']:.3f}", f"{s['time_p95_s']:.3f}", f"{s['time_max_s']:.2f}", split]
            lines.append("| " + " | ".join(cells) + " |")
    return lines


def tails(runs: dict[str, dict]) -> list[str]:
    lines = ["| run | slowest tenth: problems | their median s | share seed / optimise / verify / timing |"]
    lines.append("|" + " --- |" * 4)
    for name, out in runs.items():
        t = out["summary"]["all"]["slowest_tenth"]
        share = " / ".join(f"{100 * t['share'][k]:.0f} %" for k in SPLIT)
        lines.append(f"| {name} | {len(t['problems'])} | {t['time_median_s']:.2f} | {share} |")
    return lines


def main() -> None:
    runs = {}
    for arg in sys.argv[1:]:
        name, path = arg.split("=", 1)
        with open(path) as f:
            runs[name] = json.load(f)
    print("\n".join(rows(runs)))
    print()
    print("\n".join(tails(runs)))


if __name__ == "__main__":
    main()

"""The soak curve (docs/soak.png) from ``planner bench soak`` JSON: resident memory and its peak against solves,
with open files and threads below; a second run (``--before``, e.g. before the caches were bounded) dashed.

    .venv/bin/python docs/soak_plot.py docs/bench_soak.json --before docs/bench_soak_before.json --png docs/soak.png
"""

from __future__ import annotations

import argparse
import json

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # after the backend is chosen

from planner.files import save_figure


def series(report: dict, key: str) -> tuple[list[int], list[float]]:
    samples = report["samples"]
    return [s["solves"] for s in samples], [s[key] for s in samples]


def plot(after: dict, before: dict | None, png: str) -> None:
    fig, (mem, counts) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True, height_ratios=(2, 1))
    runs = [(after, "-", "after")] + ([(before, "--", "before")] if before else [])
    for report, style, label in runs:
        mem.plot(*series(report, "rss_mb"), style, color="tab:blue", label=f"RSS ({label})")
        mem.plot(*series(report, "peak_rss_mb"), style, color="tab:orange", label=f"peak RSS, VmHWM ({label})")
    warmup = after["warmup"]
    base = next(s for s in after["samples"] if s["solves"] >= warmup)
    mem.axvline(warmup, color="grey", lw=0.8)
    mem.axhspan(base["rss_mb"], base["rss_mb"] + after["summary"]["target_rss_growth_mb"], color="tab:green", alpha=0.1)
    mem.set_ylabel("MB")
    mem.set_title(
        f"planner bench soak: {after['samples'][-1]['solves']} solves in one process, {after['scenes']} scenes, "
        f"every {after['cloud_every']}th from a cloud\n(green: the 50 MB target above RSS at {warmup} solves; "
        "shared 2-core machine)",
        fontsize=9,
    )
    mem.legend(fontsize=8, loc="lower right")
    mem.grid(alpha=0.3)
    for key, color, label in (
        ("open_files", "tab:red", "open files"),
        ("threads_os", "tab:purple", "threads (OS)"),
        ("threads_python", "tab:brown", "threads (Python)"),
    ):
        counts.plot(*series(after, key), "-o", ms=3, color=color, label=label)
    counts.set_xlabel("solves")
    counts.set_ylabel("count")
    counts.set_ylim(bottom=0)
    counts.legend(fontsize=8)
    counts.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, png)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("json", help="planner bench soak --out JSON")
    parser.add_argument("--before", help="a second run, drawn dashed")
    parser.add_argument("--png", default="docs/soak.png")
    args = parser.parse_args()
    with open(args.json) as f:
        after = json.load(f)
    before = None
    if args.before:
        with open(args.before) as f:
            before = json.load(f)
    plot(after, before, args.png)
    print(f"wrote {args.png}")


if __name__ == "__main__":
    main()

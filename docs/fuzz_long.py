"""The fuzz tests of ``tests/test_fuzz.py`` run for minutes instead of CI's fixed examples: random seeds
(``FUZZ_RANDOM=1``), every property in turn, round after round until the time is up. Reports the examples each
property tried and every escape (an exception other than ``PlannerError``, or a broken property), as JSON.

    OMP_NUM_THREADS=1 nice -n 5 .venv/bin/python docs/fuzz_long.py --minutes 10 --json out/fuzz_long.json

A property already running when the time is up finishes its round, so the run takes a little longer.
"""

from __future__ import annotations

import argparse
import importlib.util
import inspect
import os
import resource
import sys
import tempfile
import time
import traceback
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def load_tests(scale: float):
    """tests/test_fuzz.py imported with random seeds and ``scale`` times its CI example counts."""
    os.environ["FUZZ_RANDOM"] = "1"
    os.environ["FUZZ_SCALE"] = str(scale)
    sys.path.insert(0, str(ROOT / "tests"))
    spec = importlib.util.spec_from_file_location("test_fuzz", ROOT / "tests" / "test_fuzz.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    tests = {name: fn for name, fn in vars(module).items() if name.startswith("test_") and callable(fn)}
    return module, tests


def expected_failure(fn) -> str | None:
    """The reason of a ``pytest.mark.xfail`` on ``fn`` (a known escape, reported apart), else None."""
    for mark in getattr(fn, "pytestmark", []):
        if mark.name == "xfail":
            return mark.kwargs.get("reason", "xfail")
    return None


def parameter_sets(fn) -> list[dict]:
    """The keyword sets of a ``pytest.mark.parametrize`` on ``fn`` (one empty set without one)."""
    sets: list[dict] = [{}]
    for mark in getattr(fn, "pytestmark", []):
        if mark.name == "parametrize":
            names = [n.strip() for n in mark.args[0].split(",")] if isinstance(mark.args[0], str) else mark.args[0]
            rows = [v if len(names) > 1 else (v,) for v in mark.args[1]]
            sets = [{**s, **dict(zip(names, row))} for s in sets for row in rows]
    return sets


def run(minutes: float, scale: float) -> dict:
    module, tests = load_tests(scale)
    deadline = time.monotonic() + 60.0 * minutes
    t_start, rounds, escapes, known = time.monotonic(), 0, [], []
    while time.monotonic() < deadline:
        rounds += 1
        for name, fn in tests.items():
            if time.monotonic() >= deadline:
                break
            try:
                for kwargs in parameter_sets(fn):
                    if "tmp_path" in inspect.signature(fn).parameters:  # the one fixture a property may ask for
                        with tempfile.TemporaryDirectory() as folder:
                            fn(tmp_path=Path(folder), **kwargs)
                    else:
                        fn(**kwargs)
            except (Exception, pytest.fail.Exception) as exc:  # an escape hypothesis found and shrank: go on
                entry = {
                    "test": name,
                    "round": rounds,
                    "error": f"{type(exc).__name__}: {exc}"[:2000],
                    "traceback": traceback.format_exc()[-4000:],
                }
                (known if expected_failure(fn) else escapes).append(entry)
                print(f"round {rounds} {name}: {entry['error'][:300]}", file=sys.stderr, flush=True)
        tried = sum(v for k, v in module.EXAMPLES.items() if not k.startswith("cli exit"))
        print(f"round {rounds}: {tried} examples, {len(escapes)} escapes", file=sys.stderr, flush=True)
    examples = {k: v for k, v in module.EXAMPLES.items() if not k.startswith("cli exit")}
    return {
        "minutes": (time.monotonic() - t_start) / 60.0,
        "rounds": rounds,
        "scale": scale,
        "examples": sum(examples.values()),
        "examples_per_property": examples,
        "cli_exit_codes": {k: v for k, v in module.EXAMPLES.items() if k.startswith("cli exit")},
        "escapes": escapes,
        "known_escapes_xfail": known,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--scale", type=float, default=1.0, help="times the CI example count per property and round")
    parser.add_argument("--json", help="write the report here (atomically)")
    parser.add_argument("--memory-gb", type=float, default=6.0, help="address-space limit: a runaway is a MemoryError")
    args = parser.parse_args()
    # an input that asks for billions of samples is an escape to report, not a machine brought down (one did: 20 GB)
    limit = int(args.memory_gb * 2**30)
    resource.setrlimit(resource.RLIMIT_AS, (limit, resource.getrlimit(resource.RLIMIT_AS)[1]))
    report = run(args.minutes, args.scale)
    from planner.files import write_json

    if args.json:
        write_json(args.json, report)
    print(f"{report['examples']} examples in {report['minutes']:.1f} min, {len(report['escapes'])} escapes")


if __name__ == "__main__":
    main()

"""Whether two sweeps' runs give the same metrics, cell for cell: the check that two trees train alike.

    python benchmarks/same_metrics.py <sweep dir A> <sweep dir B> [--rename OLD=NEW ...] [--added NAME ...]
        [--dropped NAME ...]

Pairs the job dirs of A and B by name (Hydra's job number) and compares each pair's
metrics.csv (every row, every column but steps/s) and summary.json (every key but the wall
time and the peak GPU memory) as the files' text holds them: equal means bit for bit. A
``--rename`` maps a column or key of A to B's name for it (a renamed diagnostic); an ``--added``
column or key, one that B's tree adds (a new diagnostic), is left out of the comparison. A
``--dropped`` column or key, one that B's tree no longer writes, is left out where B lacks it and
A holds no value (empty, zero, false or null): a dropped value is a difference, and where B
writes it, it is compared. Prints
one line per job and exits 1 if any cell differs, or if a job is in one sweep only.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

from oscar_torchrl import run_files

IGNORED = {run_files.STEPS_PER_S, "wall_time_s", "peak_gpu_memory_mb"}  # timings, not results
NO_VALUE = ("", "0", None, False, 0)  # what a dropped column or key may hold (0 == 0.0)


def _rows(path: Path, rename: dict[str, str], added: set[str]) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    # an empty cell and a column a tree does not write are the same thing: no value
    left_out = IGNORED | added
    return [{rename.get(k, k): v for k, v in row.items() if k not in left_out and v != ""} for row in rows]


def _summary(path: Path, rename: dict[str, str], added: set[str]) -> dict:
    return {rename.get(k, k): v for k, v in json.loads(path.read_text()).items() if k not in IGNORED | added}


def _no_value(value) -> bool:
    try:
        return value in NO_VALUE or float(value) == 0
    except (TypeError, ValueError):
        return False


def _differing(a: dict, b: dict, where: str, dropped: set[str] = frozenset()) -> list[str]:
    """The keys whose values differ, but a ``dropped`` one that ``b`` lacks where ``a`` holds no value."""
    return [
        f"{where}{key}: {a.get(key)} != {b.get(key)}"
        for key in sorted(a.keys() | b.keys())
        if a.get(key) != b.get(key) and not (key in dropped and key not in b and _no_value(a[key]))
    ]


def differences(
    a: Path, b: Path, rename: dict[str, str], added: set[str] = frozenset(), dropped: set[str] = frozenset()
) -> tuple[list[str], int]:
    """The cells in which job dir ``a`` and ``b`` differ (none: the same run), but ``added``'s and
    ``dropped``'s empty ones, and how many metrics cells ``a`` holds."""
    rows_a, rows_b = _rows(a / run_files.METRICS, rename, added), _rows(b / run_files.METRICS, {}, added)
    found = [] if len(rows_a) == len(rows_b) else [f"{len(rows_a)} metrics rows against {len(rows_b)}"]
    for row_a, row_b in zip(rows_a, rows_b):
        found += _differing(row_a, row_b, f"step {row_a.get('step')} {row_a.get('kind')} ", dropped)
    summary_a = _summary(a / run_files.SUMMARY, rename, added)
    summary_b = _summary(b / run_files.SUMMARY, {}, added)
    found += _differing(summary_a, summary_b, "summary ", dropped)
    return found, sum(map(len, rows_a))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path)
    parser.add_argument("b", type=Path)
    parser.add_argument("--rename", action="append", default=[], metavar="OLD=NEW")
    parser.add_argument("--added", action="append", default=[], metavar="NAME")
    parser.add_argument("--dropped", action="append", default=[], metavar="NAME")
    args = parser.parse_args(argv)
    rename = dict(item.split("=", 1) for item in args.rename)
    added, dropped = set(args.added), set(args.dropped)
    jobs_a = {p.parent.name for p in args.a.glob(f"*/{run_files.SUMMARY}")}
    jobs_b = {p.parent.name for p in args.b.glob(f"*/{run_files.SUMMARY}")}
    if not jobs_a | jobs_b:
        print(f"error: no finished job under {args.a} or {args.b}", file=sys.stderr)
        return 2
    same = True
    for job in sorted(jobs_a | jobs_b, key=lambda name: (len(name), name)):
        if job not in jobs_a or job not in jobs_b:
            print(f"{job}: in {args.a if job in jobs_a else args.b} only")
            same = False
            continue
        found, cells = differences(args.a / job, args.b / job, rename, added, dropped)
        print(
            f"{job}: "
            + ("identical" + f" ({cells} metrics cells)" if not found else f"{len(found)} differ: {found[0]}")
        )
        same &= not found
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())

"""Copies the finished jobs of a sweep into benchmarks/runs/, without their checkpoints.

    python benchmarks/keep_runs.py <sweep dir> [<sweep dir> ...] [--into benchmarks/runs]

Each finished job (one with a summary.json) keeps summary.json, metrics.csv, the resolved
config.yaml and Hydra's .hydra/config.yaml and overrides.yaml: what the sweep report reads,
so that RESULTS.md's tables are rebuilt from the repository alone
(``oscar-report benchmarks/runs/<part>``). A sweep dir's
files go to ``<into>/<sweep dir's name>/<job>/``; unfinished jobs are skipped and listed.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from oscar_torchrl import run_files

KEPT = (
    run_files.SUMMARY,
    run_files.METRICS,
    run_files.CONFIG,
    run_files.HYDRA_CONFIG,
    run_files.HYDRA_OVERRIDES,
)


def keep(sweep_dir: Path, into: Path) -> tuple[int, list[str]]:
    kept, unfinished = 0, []
    for config in sorted(sweep_dir.glob(f"*/{run_files.HYDRA_CONFIG}")):
        job = config.parent.parent
        if not (job / run_files.SUMMARY).exists():
            unfinished.append(job.name)
            continue
        target = into / sweep_dir.name / job.name
        for name in KEPT:
            (target / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(job / name, target / name)
        kept += 1
    return kept, unfinished


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweeps", nargs="+", type=Path)
    parser.add_argument("--into", type=Path, default=Path(__file__).parent / "runs")
    args = parser.parse_args(argv)
    for sweep in args.sweeps:
        if not sweep.is_dir():
            print(f"error: {sweep} is not a directory", file=sys.stderr)
            return 2
        kept, unfinished = keep(sweep, args.into)
        print(
            f"{sweep}: kept {kept} finished jobs"
            + (f"; unfinished: {', '.join(unfinished)}" if unfinished else "")
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Summarise Hydra multirun directories: which algorithm is better, and how sure we are.

    oscar-report multirun/2026-12-14_10-00-00 [more dirs] [--out DIR] [--resamples R] [--seed S]
    python -m oscar_torchrl.report ...

Jobs are grouped by (env, dataset, algo, and any swept key such as ood.alpha or
loss.beta). Per group it prints the **last** evaluation's normalized score (the headline:
mean over seeds, 95% percentile-bootstrap CI), the final window's (each run's mean over
its last 3 evaluations, a steadier reading of where it ended; mean over seeds and CI),
the best evaluation's score (mean over seeds; higher than the last, and not what the
field reports as the result), the number of seeds, the failed jobs, and the jobs a
signal interrupted that have not been resumed yet (listed apart: they are not failures).
A group with fewer than 5 seeds gets its seeds' range as the interval, marked ``*``; a
group of at most 10 seeds has each seed's last score and final window listed. Per task,
OSCAR's seeds are compared with each other group's: P(OSCAR > it) over the seed pairs and
the two-sided Mann-Whitney U test's p, of the last scores and of the final windows. Then, per
algorithm across all tasks, the interquartile mean (IQM) of the last scores with a 95%
stratified-bootstrap CI, and the probability that OSCAR improves on each baseline,
computed as rliable computes them (below).

Where OSCAR's D_ood was built, its Table 2 statistics (l2 distance to D, the
VAE's reconstruction error on D and D_ood) are printed too, and where a SAC-family
run has the estimation check, the last evaluation's normalized Q bias per group.
The plots, as PNGs in ``--out`` (default: the first directory): learning_curves.png
(one panel per task, a thin line per seed and the mean per algorithm with its band),
q_bias.png (the same for the Q bias),
aggregate_iqm.png (IQM per algorithm with its CI), performance_profile.png (the
fraction of runs above each score, over the tasks compared, with a stratified
bootstrap band; ablations over the same tasks dashed) and, when beta varies,
score_vs_beta.png.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from oscar_torchrl import run_files
from oscar_torchrl.report import statistics
from oscar_torchrl.report.plots import plot_report
from oscar_torchrl.report.runs import collect_jobs
from oscar_torchrl.report.statistics import DEFAULT_RESAMPLES, aggregate
from oscar_torchrl.report.tables import format_table

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, epilog=statistics.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("multirun_dirs", type=Path, nargs="+")
    parser.add_argument(
        "--out", type=Path, default=None, help="where to write the plots (default: the first dir)"
    )
    parser.add_argument(
        "--resamples", type=int, default=DEFAULT_RESAMPLES, help="bootstrap resamples (default %(default)s)"
    )
    parser.add_argument("--seed", type=int, default=0, help="the bootstrap's seed (default %(default)s)")
    args = parser.parse_args(argv)
    for directory in args.multirun_dirs:
        if not directory.is_dir():
            print(f"error: {directory} is not a directory", file=sys.stderr)
            return 2
    if args.resamples < 100:
        print(f"error: --resamples must be at least 100, got {args.resamples}", file=sys.stderr)
        return 2
    jobs = collect_jobs(*args.multirun_dirs)
    if not jobs:
        print(
            f"error: no Hydra job directories (with {run_files.HYDRA_CONFIG}) under "
            f"{', '.join(map(str, args.multirun_dirs))}",
            file=sys.stderr,
        )
        return 2
    results = aggregate(jobs, resamples=args.resamples, seed=args.seed)
    print(format_table(jobs, results, resamples=args.resamples, seed=args.seed))
    for path in plot_report(
        jobs, results, args.out or args.multirun_dirs[0], resamples=args.resamples, seed=args.seed
    ):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

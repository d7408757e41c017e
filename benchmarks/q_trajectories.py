"""Q on the data over training, per group of runs (RESULTS.md's "Is it the data?").

    python benchmarks/q_trajectories.py <sweep dir> [<sweep dir> ...] [--steps 2000,10000,20000]
        [--plot FILE]

Groups the finished jobs as the sweep report does (task, algorithm and swept keys) and prints,
per group, the mean over seeds of metrics.csv's ``q_data`` (mean Q on the dataset's pairs) at
the train rows nearest ``--steps``, with the VAE's reconstruction error of D and D_ood from
summary.json where the run built D_ood. ``--plot`` draws q_data against the step, one line per
group. Reads run dirs only (oscar_torchrl.train.run_files names their files).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from oscar_torchrl.report.runs import collect_jobs, group_jobs
from oscar_torchrl.train import run_files


def q_curve(job) -> dict[int, float]:
    rows = run_files.read_metrics(job.directory / run_files.METRICS, kinds=(run_files.TRAIN,))
    return {int(r["step"]): float(r["q_data"]) for r in rows if r.get("q_data")}


def nearest(curve: dict[int, float], step: int) -> float:
    if not curve:
        return math.nan
    return curve[min(curve, key=lambda s: abs(s - step))]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweeps", nargs="+", type=Path)
    parser.add_argument("--steps", default="2000,5000,10000,15000,20000")
    parser.add_argument("--plot", type=Path, default=None)
    args = parser.parse_args(argv)
    steps = [int(s) for s in args.steps.split(",")]
    jobs = [job for job in collect_jobs(*args.sweeps) if job.done]
    if not jobs:
        print("error: no finished job under the given dirs", file=sys.stderr)
        return 2
    groups = group_jobs(jobs)
    print(
        "| group | seeds | " + " | ".join(f"q_data at {s:,}" for s in steps) + " | recon. error D / D_ood |"
    )
    print("|---|---|" + "---|" * len(steps) + "---|")
    curves = {}
    for (task, name), members in groups.items():
        per_job = [q_curve(job) for job in members]
        curves[f"{task} {name}"] = per_job
        means = [np.mean([nearest(c, s) for c in per_job]) for s in steps]
        errors = [job.summary.get("ood_reconstruction_error") for job in members]
        recon = (
            f"{np.mean([e['data'] for e in errors]):.4g} / {np.mean([e['ood'] for e in errors]):.4g}"
            if all(errors)
            else ""
        )
        print(
            f"| {task} {name} | {len(members)} | " + " | ".join(f"{m:.1f}" for m in means) + f" | {recon} |"
        )
    if args.plot is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 4))
        for label, per_job in curves.items():
            common = sorted(set.intersection(*(set(c) for c in per_job)))
            ax.plot(common, [np.mean([c[s] for c in per_job]) for s in common], label=label)
        ax.axhline(0.0, color="grey", linewidth=0.5)  # CQL pushes q_data below zero early on
        ax.set_xlabel("gradient step")
        ax.set_ylabel("q_data (mean Q on the data), mean over seeds")
        fig.legend(loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=2, fontsize="small")
        fig.tight_layout()
        args.plot.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.plot, dpi=80, bbox_inches="tight")
        print(f"wrote {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

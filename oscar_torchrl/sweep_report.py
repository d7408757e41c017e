"""Summarise a Hydra multirun directory like the paper's Table 3.

    python -m oscar_torchrl.sweep_report multirun/2026-12-14_10-00-00 [--out DIR]

Prints the final normalized score, mean ± std over seeds, for each (alpha, beta),
marks failed jobs with their error line, and writes two PNG plots: the score
against beta (one line per alpha) and the learning curves.
"""
from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import OmegaConf

__all__ = ["Job", "collect_jobs", "format_table", "plot_sweep", "main"]


@dataclass
class Job:
    directory: Path
    alpha: float
    beta: float
    seed: int
    summary: dict | None = None
    error: str | None = None
    curve: list[tuple[int, float]] = field(default_factory=list)

    @property
    def failed(self) -> bool:
        return self.summary is None


def _read_curve(path: Path) -> list[tuple[int, float]]:
    if not path.exists():
        return []
    with path.open(newline="") as handle:
        return [(int(r["step"]), float(r["normalized_score"])) for r in csv.DictReader(handle) if r["kind"] == "eval"]


def collect_jobs(multirun_dir: Path) -> list[Job]:
    """Every job directory (one holding .hydra/config.yaml) under ``multirun_dir``."""
    jobs = []
    for config_path in sorted(multirun_dir.glob("**/.hydra/config.yaml")):
        directory = config_path.parent.parent
        config = OmegaConf.to_container(OmegaConf.load(config_path))
        summary_path, error_path = directory / "summary.json", directory / "error.txt"
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else None
        if summary is not None:
            error = None
        elif error_path.exists():
            error = error_path.read_text().strip().splitlines()[0]
        else:
            error = "no summary.json (the job did not finish)"
        jobs.append(
            Job(
                directory=directory,
                alpha=float(config["ood"]["alpha"]),
                beta=float(config["loss"]["beta"]),
                seed=int(config["seed"]),
                summary=summary,
                error=error,
                curve=_read_curve(directory / "metrics.csv"),
            )
        )
    return jobs


def _groups(jobs: list[Job]) -> dict[tuple[float, float], list[Job]]:
    groups: dict[tuple[float, float], list[Job]] = defaultdict(list)
    for job in jobs:
        groups[(job.alpha, job.beta)].append(job)
    return dict(sorted(groups.items()))


def format_table(jobs: list[Job]) -> str:
    lines = [f"{'alpha':>8} {'beta':>6}  {'final normalized score':>24}  {'seeds':>5}  failed"]
    for (alpha, beta), group in _groups(jobs).items():
        scores = [job.summary["final_normalized_score"] for job in group if not job.failed]
        if scores:
            std = statistics.stdev(scores) if len(scores) > 1 else 0.0
            cell = f"{statistics.mean(scores):.1f} ± {std:.1f}"
        else:
            cell = "FAILED"
        failed = sum(job.failed for job in group)
        lines.append(f"{alpha:>8g} {beta:>6g}  {cell:>24}  {len(scores):>5}  {failed or ''}")
    failures = [job for job in jobs if job.failed]
    if failures:
        lines.append("")
        lines.append("failed jobs:")
        lines += [f"  {job.directory.name} (alpha={job.alpha:g}, beta={job.beta:g}, seed={job.seed}): {job.error}" for job in failures]
    return "\n".join(lines)


def plot_sweep(jobs: list[Job], out_dir: Path) -> list[Path]:
    """score_vs_beta.png and learning_curves.png in ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    groups = _groups(jobs)
    fig, ax = plt.subplots(figsize=(6, 4))
    for alpha in sorted({a for a, _ in groups}):
        points = []
        for (a, beta), group in groups.items():
            scores = [job.summary["final_normalized_score"] for job in group if not job.failed]
            if a == alpha and scores:
                points.append((beta, statistics.mean(scores), statistics.stdev(scores) if len(scores) > 1 else 0.0))
        if points:
            betas, means, stds = zip(*points)
            ax.errorbar(betas, means, yerr=stds, marker="o", capsize=3, label=f"alpha={alpha:g}")
    ax.set_xlabel("beta")
    ax.set_ylabel("final normalized score")
    ax.set_title("OSCAR: score against beta (mean ± std over seeds)")
    ax.legend()
    fig.tight_layout()
    score_path = out_dir / "score_vs_beta.png"
    fig.savefig(score_path, dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4))
    for (alpha, beta), group in groups.items():
        curves = [dict(job.curve) for job in group if job.curve]
        if not curves:
            continue
        steps = sorted(set.intersection(*(set(c) for c in curves)))
        ax.plot(steps, [statistics.mean(c[s] for c in curves) for s in steps], marker=".", label=f"alpha={alpha:g}, beta={beta:g}")
    ax.set_xlabel("gradient step")
    ax.set_ylabel("normalized score")
    ax.set_title("OSCAR: learning curves (mean over seeds)")
    ax.legend(fontsize="small")
    fig.tight_layout()
    curve_path = out_dir / "learning_curves.png"
    fig.savefig(curve_path, dpi=120)
    plt.close(fig)
    return [score_path, curve_path]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("multirun_dir", type=Path)
    parser.add_argument("--out", type=Path, default=None, help="where to write the plots (default: the multirun dir)")
    args = parser.parse_args(argv)
    if not args.multirun_dir.is_dir():
        print(f"error: {args.multirun_dir} is not a directory", file=sys.stderr)
        return 2
    jobs = collect_jobs(args.multirun_dir)
    if not jobs:
        print(f"error: no Hydra job directories (with .hydra/config.yaml) under {args.multirun_dir}", file=sys.stderr)
        return 2
    print(format_table(jobs))
    for path in plot_sweep(jobs, args.out or args.multirun_dir):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

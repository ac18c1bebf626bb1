"""Training curves of one or more runs as an image: `python -m learner.plot RUN_DIR... --out curves.png`.

Two panels per run family: success rate against wall time and against env steps. Solid lines are the
training success (mean of the last 100 exploring episodes, `metrics.jsonl`); dots are the greedy
evaluations the learner had its evaluator play (`greedy.jsonl`).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from learner.progress import read_jsonl


def training_success(metrics: list[dict]) -> list[float]:
    """The training success of each metrics record; NaN (a gap in the line) where the window is empty:
    just after a curriculum stage or the safety phase began the rate reads 0 (and there is no mean
    return), which is no collapse."""
    return [math.nan if r.get("mean_return") is None else r["success_rate"] for r in metrics]


def plot_runs(run_dirs: list[Path], out: Path, labels: list[str] | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_time, ax_steps) = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for k, run_dir in enumerate(run_dirs):
        label = labels[k] if labels and k < len(labels) else run_dir.name
        metrics = [r for r in read_jsonl(run_dir / "metrics.jsonl") if r.get("episodes", 0) >= 100]
        greedy = read_jsonl(run_dir / "greedy.jsonl")
        colour = f"C{k}"
        if metrics:
            minutes = [r["time_s"] / 60 for r in metrics]
            steps = [r["env_steps"] / 1e6 for r in metrics]
            success = training_success(metrics)
            ax_time.plot(minutes, success, color=colour, label=f"{label} (training, eps-greedy)")
            ax_steps.plot(steps, success, color=colour)
        if greedy:
            ax_time.plot([g["time_s"] / 60 for g in greedy], [g["success_rate"] for g in greedy], "o",
                         color=colour, markersize=4, label=f"{label} (greedy evaluations)")
            ax_steps.plot([g["env_steps"] / 1e6 for g in greedy], [g["success_rate"] for g in greedy], "o",
                          color=colour, markersize=4)
    ax_time.set_xlabel("wall time [min]")
    ax_steps.set_xlabel("env steps [millions]")
    ax_time.set_ylabel("success rate")
    for ax in (ax_time, ax_steps):
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
    ax_time.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m learner.plot", description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run folders written by python -m learner")
    parser.add_argument("--out", default="curves.png", help="image file to write (PNG)")
    parser.add_argument("--labels", nargs="*", help="one label per run (default: folder names)")
    args = parser.parse_args(argv)
    runs = [Path(r) for r in args.runs]
    missing = [str(r) for r in runs if not (r / "metrics.jsonl").is_file()]
    if missing:
        print(f"error: no metrics.jsonl in {', '.join(missing)}; give run folders of `python -m learner`",
              file=sys.stderr)
        return 2
    plot_runs(runs, Path(args.out), args.labels)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Ship a trained model: `python -m learner.export RUN_DIR --name static [--out models]`.

Copies `RUN_DIR/model.pt` to `models/<name>.pt` (a small torch file loadable with
`weights_only=True`: state dict + metadata) and writes `models/<name>.json` beside it, a readable
metadata file: stage, observation layout, network (widths, dropout, dueling heads, actions), the
run's full config, training wall time, env steps, updates, episodes, with `replay.prioritized` the
replay's priority counters at the end (`priorities_applied`, `priorities_stale`: the last
metrics.jsonl line's), the git commit it was trained at, the training command, and, when given,
the greedy evaluation that qualified it.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from common.network import load_model
from learner.progress import read_jsonl


def export_model(run_dir: Path, name: str, out_dir: Path, command: str = "", evaluation: dict | None = None,
                 wall_time_s: float | None = None) -> tuple[Path, Path]:
    source = run_dir / "model.pt"
    net, meta = load_model(source)  # weights_only=True inside; refuses anything else
    out_dir.mkdir(parents=True, exist_ok=True)
    model_path = out_dir / f"{name}.pt"
    shutil.copyfile(source, model_path)
    greedy = read_jsonl(run_dir / "greedy.jsonl")
    config = meta.get("config") or {}
    priorities = {}
    if config.get("replay", {}).get("prioritized"):
        metrics = read_jsonl(run_dir / "metrics.jsonl")
        replay = metrics[-1].get("replay", {}) if metrics else {}
        priorities = {k: replay.get(k) for k in ("priorities_applied", "priorities_stale")}
    info = {
        "name": name,
        "file": model_path.name,
        "stage": meta.get("stage"),
        "layout": meta.get("layout"),
        "network": {"hidden": list(net.hidden), "dropout": net.dropout, "dueling": net.dueling,
                    "num_actions": net.num_actions},
        "training": {
            "command": command,
            "wall_time_s": wall_time_s,
            "learner_time_s": meta.get("training_time_s"),
            "env_steps": meta.get("env_steps"),
            "updates": meta.get("updates"),
            "episodes": meta.get("episodes"),
            "final_training_success": meta.get("success_rate"),
            "stop_reason": meta.get("stop_reason"),
            "safety_from_env_steps": meta.get("safety_from_env_steps"),
            "selected": meta.get("selected"),
            "last_greedy_check": greedy[-1] if greedy else None,
            **priorities,
        },
        "evaluation": evaluation,
        "commit": meta.get("commit") or meta.get("git_commit"),
        "config": meta.get("config"),
    }
    info_path = out_dir / f"{name}.json"
    info_path.write_text(json.dumps(info, indent=2) + "\n")
    return model_path, info_path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m learner.export", description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", help="a run folder of python -m learner (with model.pt)")
    parser.add_argument("--name", required=True, help="model name, e.g. static -> models/static.pt")
    parser.add_argument("--out", default="models", help="folder to write into (default models/)")
    parser.add_argument("--command", default="", help="the training command, recorded in the metadata")
    parser.add_argument("--wall-time-s", type=float, default=None, help="training wall time measured outside")
    parser.add_argument("--evaluation", default=None, help="JSON file of a greedy evaluation to record")
    args = parser.parse_args(argv)
    try:
        evaluation = json.loads(Path(args.evaluation).read_text()) if args.evaluation else None
        model_path, info_path = export_model(Path(args.run_dir), args.name, Path(args.out), args.command,
                                             evaluation, args.wall_time_s)
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {model_path} and {info_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Checkpoints and the final model of a run.

A run folder holds:

    config.toml                 the resolved configuration (written first)
    checkpoints/step-XXXXXXXX.pt periodic training state (torch state dicts + plain counters)
    model.pt                    the final network (common.network.save_model, with metadata)
    metrics.jsonl, episodes.jsonl

A checkpoint is a dict of tensors, numbers, strings and lists only, so it loads with
`torch.load(..., weights_only=True)` (no pickle of arbitrary objects). Writes are atomic: a temporary
file in the same folder, fsync, then `os.replace`, so a SIGKILL mid-write leaves the previous
checkpoint intact. `--resume RUN_DIR` loads the newest one that loads (`latest_good_checkpoint`):
a damaged newer one (cut short by a full disk, say) is set aside as `step-XXXXXXXX.pt.damaged`.
"""

from __future__ import annotations

import errno
import io
import os
import re
import subprocess
import time
from pathlib import Path

import torch

CHECKPOINT_DIR = "checkpoints"
CHECKPOINT_PATTERN = re.compile(r"^step-(\d+)\.pt$")
MODEL_FILE = "model.pt"


def checkpoint_path(run_dir: str | Path, updates: int) -> Path:
    return Path(run_dir) / CHECKPOINT_DIR / f"step-{updates:08d}.pt"


OUT_OF_SPACE = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)  # a full disk, a full quota, a file size limit


def out_of_space(e: BaseException) -> bool:
    """Whether `e` is a write that failed for want of space."""
    return isinstance(e, OSError) and e.errno in OUT_OF_SPACE


def disk_full_message(e: OSError, what: str, run_dir: str | Path) -> str:
    """What a write that found no space means for the run: `what` happened, and its last good checkpoint."""
    return (f"out of disk space writing {e.filename or 'to the run folder'} ({e.strerror}): {what}, "
            f"the last good checkpoint is {latest_checkpoint(run_dir) or 'none'}")


def atomic_torch_save(obj: dict, path: str | Path) -> Path:
    """torch.save to a temporary sibling, fsync, then rename over `path`. Serialised in memory first:
    torch's own writer reports a full disk as a RuntimeError, a plain write as OSError(ENOSPC)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    data = io.BytesIO()
    torch.save(obj, data)
    try:
        with open(tmp, "wb") as f:
            f.write(data.getbuffer())
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def save_checkpoint(run_dir: str | Path, state: dict, updates: int, keep: int = 3) -> Path:
    """Write `state` as checkpoints/step-<updates>.pt and keep only the newest `keep` files."""
    path = atomic_torch_save(state, checkpoint_path(run_dir, updates))
    for old in list_checkpoints(run_dir)[:-keep] if keep > 0 else []:
        old.unlink(missing_ok=True)
    return path


def list_checkpoints(run_dir: str | Path) -> list[Path]:
    """Checkpoint files of a run, oldest first (by update count)."""
    folder = Path(run_dir) / CHECKPOINT_DIR
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := CHECKPOINT_PATTERN.match(p.name))]
    return [p for _, p in sorted(found)]


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    found = list_checkpoints(run_dir)
    return found[-1] if found else None


def latest_good_checkpoint(run_dir: str | Path) -> tuple[Path | None, list[tuple[Path, str]]]:
    """The newest checkpoint of a run that loads (None if none does), and each newer one with why it does not."""
    damaged = []
    for path in reversed(list_checkpoints(run_dir)):
        try:
            load_checkpoint(path)
        except CheckpointError as e:
            damaged.append((path, str(e)))
            continue
        return path, damaged
    return None, damaged


def set_aside(path: Path) -> Path:
    """Rename a damaged checkpoint to `<name>.damaged`, out of the way of `list_checkpoints`, kept to look at."""
    aside = path.with_name(path.name + ".damaged")
    os.replace(path, aside)
    return aside


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict:
    """Load a checkpoint with weights_only=True; raises CheckpointError with a reason."""
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {path} does not exist") from None
    except Exception as e:  # a truncated or foreign file: say which and why
        raise CheckpointError(f"checkpoint {path} cannot be loaded: {e}") from None
    if not isinstance(state, dict) or "learner" not in state or "counters" not in state:
        raise CheckpointError(f"checkpoint {path} is not an arenaz learner checkpoint")
    return state


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used; the message says which and why."""


class PeriodicCheckpointer:
    """Says when the next periodic checkpoint is due (every `every_s` seconds of wall time)."""

    def __init__(self, run_dir: str | Path, every_s: float, keep: int = 3) -> None:
        self.run_dir = Path(run_dir)
        self.every_s = every_s
        self.keep = keep
        self._last = time.monotonic()
        self.saved = 0

    def due(self, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        return self.every_s > 0 and now - self._last >= self.every_s

    def save(self, state: dict, updates: int) -> Path:
        path = save_checkpoint(self.run_dir, state, updates, keep=self.keep)
        self._last = time.monotonic()
        self.saved += 1
        return path


def git_commit() -> str | None:
    """The commit of the source tree this code runs from, if it is a git checkout."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None

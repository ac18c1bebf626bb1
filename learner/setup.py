"""Setting a run up: its config and folder, its children, and where its network starts from.

- `resolve(args)`: the command line (defaults < --config < --set < the learner's flags) and, with
  --resume, the run folder's own config; the run folder, run id, listen endpoint and the schedule.
  Whatever would fail later is refused here, before anything starts, with one line: a run folder
  that cannot be written (a file in its place, read-only, on a read-only mount), an --init-model
  file that is not a model for this run. `write_run_config` writes the folder's config.toml.
- `Children`: the replay service and N actors as supervised child processes connected to the
  learner's endpoint; first it stops children a killed earlier learner of the run left behind.
- `init_from_model` (--init-model: fine-tune a trained model) and `resume` (--resume: a checkpoint's
  networks, optimizer, counters, phase and kept candidate).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch

from common import wire
from common.arena.observation import ObservationLayout, arena_layout
from common.cli import config_from_args
from common.config import STAGES, Config, ConfigError, NetworkConfig
from common.keys import Keys, new_run_id
from common.network import QNetwork, load_model, widen_inputs
from common.transport import free_loopback_endpoint
from learner.checkpoint import CHECKPOINT_DIR, CheckpointError, latest_good_checkpoint, load_checkpoint, set_aside
from learner.dqn import DQNLearner
from learner.progress import Progress
from learner.schedule import CURRICULUM, Phase, Schedule, build_schedule
from learner.selection import SafestWeights
from learner.supervisor import Supervisor

ENDPOINT_FILE = "endpoint.txt"  # the learner's listen endpoint, reused by --resume
CREDENTIALS_FILE = "credentials.json"  # the run's passwords (common/trust.py), reused by --resume


@dataclass
class RunSetup:
    """Everything resolved before training starts."""

    config: Config
    stage: str  # one of STAGES, or "curriculum"
    phases: list[Phase]
    run_dir: Path
    run_id: str
    listen: list[str]
    connect: list[str]
    spawn: bool
    num_actors: int
    resume_from: Path | None
    reused_endpoint: bool = False  # --resume after an unclean end: the old endpoint, orphans may reconnect

    @property
    def stages(self) -> list[str]:
        return Schedule(self.phases).stages


def resolve(args: argparse.Namespace) -> RunSetup:
    """Turn the command line into a RunSetup; raises ConfigError with a helpful message."""
    resume_from = _resume_checkpoint(args) if args.resume else None
    config = config_from_args(args, exit_on_error=False)  # --config, --set, the flags, --connect/--listen/...
    learner = config.learner
    stage = args.stage or (_stage_of(config) if resume_from else config.arena.stage)
    if stage not in (*STAGES, CURRICULUM):
        raise ConfigError(f"unknown stage {stage!r}; allowed: {', '.join(STAGES)}, {CURRICULUM}")
    if stage == CURRICULUM:
        config.arena.semantic_observation = True  # one network, one layout for every stage
        learner.curriculum = True
    phases = build_schedule(stage, config)
    config.arena.stage = phases[0].stage
    if learner.device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError("--device cuda asked for, but torch sees no CUDA device here; use --device cpu")

    if resume_from is None:
        run_dir = Path(learner.run_dir or f"runs/{stage}-{time.strftime('%Y%m%d-%H%M%S')}")
        if (run_dir / "checkpoints").is_dir() and any((run_dir / "checkpoints").iterdir()):
            raise ConfigError(f"{run_dir} already holds a run; use --resume {run_dir} or pick another --run-dir")
        if learner.init_model:  # refused now, not after the session opened
            init_model_network(learner.init_model, _layout(config, phases), config.network)
        check_run_dir(run_dir)
    else:
        run_dir = Path(args.resume)
        if config.zenoh.credentials == str(Path(learner.run_dir) / CREDENTIALS_FILE):
            config.zenoh.credentials = ""  # the run's own file, written relative to where it was started
    learner.run_dir = str(run_dir)
    run_id = config.zenoh.run_id or new_run_id()
    config.zenoh.run_id = run_id
    # the run's own credentials unless the config names a file (several machines); children read the path
    config.zenoh.credentials = config.zenoh.credentials or str(run_dir / CREDENTIALS_FILE)

    listen = list(args.listen) if args.listen else _default_listen(config, run_dir if resume_from else None)
    connect = list(config.zenoh.connect)
    # the written config is the children's: they listen on a free loopback port and get --connect
    config.zenoh.listen = ["tcp/127.0.0.1:0"]
    num_actors = learner.num_actors or max(1, learner.actors_per_core * (os.cpu_count() or 1))
    saved = run_dir / ENDPOINT_FILE
    reused = bool(resume_from and saved.is_file() and listen == [saved.read_text().strip()])
    return RunSetup(config.validate(), stage, phases, run_dir, run_id, listen, connect, not args.no_spawn,
                    num_actors, resume_from, reused)


def children_insert_endpoint(config: Config) -> str:
    """The replay's insert network for the children the learner starts (`common/trust.py`): the
    configured `replay.insert_endpoint`, else a free loopback port (new at every start, so a resumed
    run never meets an orphan's); "" without logins (a peer mesh: chunks take one hop anyway)."""
    if not config.zenoh.auth:
        return ""
    return config.replay.insert_endpoint or free_loopback_endpoint()


def _resume_checkpoint(args: argparse.Namespace) -> Path:
    """--resume RUN_DIR: read the run folder's config (args.config) and return its newest checkpoint that
    loads; newer ones that do not (cut short) are set aside, saying so."""
    run_dir = Path(args.resume)
    config_file = run_dir / "config.toml"
    if not config_file.is_file():
        raise ConfigError(f"--resume {run_dir}: no config.toml there; is it a run folder of `python -m learner`?")
    if args.config:
        raise ConfigError("--resume takes the config of the run folder; drop --config (--set still applies)")
    args.config = str(config_file)
    check_run_dir(run_dir)
    checkpoint, damaged = latest_good_checkpoint(run_dir)
    if checkpoint is None:
        why = "".join(f"; {why}" for _, why in damaged) if damaged else " (nothing to resume)"
        raise ConfigError(f"--resume {run_dir}: no checkpoint in {run_dir / CHECKPOINT_DIR} loads{why}")
    for path, why in damaged:
        print(f"warning: {why}; set aside as {set_aside(path).name}", file=sys.stderr, flush=True)
    if damaged:
        print(f"resuming from the older checkpoint {checkpoint.name}, the newest that loads", flush=True)
    return checkpoint


RUN_SUBFOLDERS = (CHECKPOINT_DIR, "logs")  # written by the learner and its supervisor


def check_run_dir(run_dir: Path) -> None:
    """Make the run folder and its subfolders, and write a probe file in each; raise ConfigError saying
    why when that is impossible (a file in the way, a read-only folder or mount, no permission)."""
    for folder in (run_dir, *(run_dir / name for name in RUN_SUBFOLDERS)):
        if folder.exists() and not folder.is_dir():
            raise ConfigError(f"run folder {folder} is a file, not a folder; pick another --run-dir")
        try:
            folder.mkdir(parents=True, exist_ok=True)
            tempfile.NamedTemporaryFile(dir=folder, prefix=".write-probe-").close()  # deleted on close
        except OSError as e:
            raise ConfigError(f"run folder {folder} cannot be written: {e.strerror or e}") from None


def write_run_config(setup: RunSetup) -> None:
    """Write `<run_dir>/config.toml` (what the children read); ConfigError when the disk refuses it."""
    try:
        (setup.run_dir / "config.toml").write_text(setup.config.to_toml())
    except OSError as e:
        raise ConfigError(f"cannot write {setup.run_dir / 'config.toml'}: {e.strerror or e}") from None


def _layout(config: Config, phases: list[Phase]) -> ObservationLayout:
    """The observation layout the run's network takes (as the training builds it)."""
    return arena_layout(config.arena, phases[0].stage)


def _stage_of(config: Config) -> str:
    return CURRICULUM if config.learner.curriculum else config.arena.stage


def _default_listen(config: Config, previous_run_dir: Path | None) -> list[str]:
    """A concrete loopback endpoint (children need a port to connect to); reuse the old one on --resume.

    Reusing it lets children orphaned by a killed learner reconnect, so the new learner can stop them.
    """
    if previous_run_dir is not None:
        saved = previous_run_dir / ENDPOINT_FILE
        if saved.is_file():
            endpoint = saved.read_text().strip()
            if endpoint and _port_free(endpoint):
                return [endpoint]
    configured = [ep for ep in config.zenoh.listen if not ep.endswith(":0")]
    return configured or [free_loopback_endpoint()]


def _port_free(endpoint: str) -> bool:
    host, _, port = endpoint.partition("/")[2].rpartition(":")
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            # as a listener binds: connections of the killed learner left in TIME_WAIT do not make it busy
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host.strip("[]"), int(port)))
        return True
    except (OSError, ValueError):
        return False


# ---- the children -------------------------------------------------------------------------------
class Children:
    """The run's replay service and actors as supervised child processes (learner/supervisor.py).

    The actors are started once: they ask the learner for the run's phase at start-up and switch
    phase when it announces one, so they keep running across the whole schedule.
    """

    def __init__(self, setup: RunSetup, session, keys: Keys, on_failure: Callable[[str], None] | None = None) -> None:
        self.setup = setup
        self.session = session
        self.keys = keys
        self.on_failure = on_failure  # called with why, when a child fails so that the run cannot go on
        self.supervisor: Supervisor | None = None

    def start(self, stage: str, view=None) -> None:
        """Stop orphans, then start replay and the actors (`stage`: the current phase's, until asked)."""
        setup, lc = self.setup, self.setup.config.learner
        endpoint = setup.listen[0]
        self._stop_orphans()
        (setup.run_dir / ENDPOINT_FILE).write_text(endpoint + "\n")
        self.supervisor = Supervisor(self.session, self.keys, setup.run_id, setup.run_dir,
                                     setup.run_dir / "config.toml", endpoint, namespace=setup.config.zenoh.namespace,
                                     insert_endpoint=children_insert_endpoint(setup.config),
                                     max_failures_in_row=lc.max_child_failures, on_failure=self.on_failure)
        self.supervisor.add_replay()
        view_args = []
        if view is not None and view.url:
            view_args = ["--view-connect", view.url, "--view-recording-id", view.recording_id]
        self.supervisor.add_actors(setup.num_actors, stage, lc.seed, niceness=lc.actor_niceness,
                                   first_actor_extra=view_args)
        self.supervisor.start()
        print(f"started replay + {setup.num_actors} actors (logs in {setup.run_dir / 'logs'})", flush=True)

    def stop(self, clean: bool = True) -> None:
        """Stop every child (idempotent); after a clean end there are no orphans to look for."""
        if self.supervisor is None:
            return
        self.supervisor.stop()
        self.supervisor = None
        if clean:
            (self.setup.run_dir / ENDPOINT_FILE).unlink(missing_ok=True)

    def _stop_orphans(self) -> None:
        """Children of a killed earlier learner of this run may still be up: stop them before spawning.

        Only after an unclean end: a learner that finished removes its endpoint file.
        """
        if self.setup.resume_from is None or not self.setup.reused_endpoint:
            return
        # give orphans time to reconnect to the reused endpoint: zenoh retries a lost connect endpoint with a
        # backoff of up to 4 s (connect/retry defaults), so 3 s was too short to see them
        deadline = time.monotonic() + 6.0
        while time.monotonic() < deadline:
            if _alive_tokens(self.session, self.keys):
                break
            time.sleep(0.2)
        tokens = _alive_tokens(self.session, self.keys)
        if not tokens:
            return
        print(f"stopping {len(tokens)} process(es) left over from the earlier run: {', '.join(tokens)}", flush=True)
        self.session.put(self.keys.control, wire.encode(wire.Control(command="stop"), self.setup.run_id))
        deadline = time.monotonic() + 15.0
        while _alive_tokens(self.session, self.keys) and time.monotonic() < deadline:
            time.sleep(0.2)


def _alive_tokens(session, keys: Keys) -> list[str]:
    try:
        replies = session.liveliness().get(keys.alive_all, timeout=1.0)
        return sorted(str(r.ok.key_expr).split("/alive/", 1)[-1] for r in replies if r.ok is not None)
    except Exception:
        return []


# ---- where the network starts -------------------------------------------------------------------
def init_from_model(dqn: DQNLearner, path: str, layout: ObservationLayout, network: NetworkConfig) -> None:
    """Start from a trained model's weights (fine-tuning); optimizer and counters start fresh."""
    net, meta = init_model_network(path, layout, network)
    dqn.net.load_state_dict(net.state_dict())
    dqn.sync_target()
    print(f"network initialised from {path} (trained on {meta.get('stage')})", flush=True)


def init_model_network(path: str, layout: ObservationLayout, network: NetworkConfig) -> tuple[QNetwork, dict]:
    """The --init-model file's network, fitted to `layout` (and its metadata); raises ConfigError
    naming the file and why when it is not a model, or not one this run's network can start from."""
    try:
        net, meta = load_model(path)
    except (OSError, ValueError) as e:
        raise ConfigError(f"--init-model {path}: {e}") from None
    model_layout = ObservationLayout.from_dict(meta["layout"])
    if model_layout != layout:
        # a layout that appends inputs (the semantic ones, more people, velocities, scan history) starts
        # from a network without them, zero weights on the new inputs
        if layout.extends(model_layout):
            net = widen_inputs(net, layout.size)
        else:
            raise ConfigError(f"--init-model {path} has layout {model_layout.name}, this run trains {layout.name}")
    if list(net.hidden) != list(network.hidden):
        raise ConfigError(f"--init-model {path} has hidden widths {list(net.hidden)}, this run's network is "
                          f"{network.hidden}; pass --set network.hidden={list(net.hidden)}")
    if net.dueling != network.dueling:
        raise ConfigError(f"--init-model {path} is a {'dueling' if net.dueling else 'plain'} network, this run's is "
                          f"not; pass --set network.dueling={str(net.dueling).lower()}")
    return net, meta


def resume(path: Path, dqn: DQNLearner, progress: Progress, schedule: Schedule, safest: SafestWeights,
           layout: ObservationLayout) -> int:
    """Restore a checkpoint into the run's parts; returns the weights version it had reached."""
    state = load_checkpoint(path, map_location=dqn.device)
    if state.get("layout") != layout.name:
        raise CheckpointError(f"{path} was trained with layout {state.get('layout')}, this run uses {layout.name}")
    dqn.load_state_dict(state["learner"])
    progress.load_state_dict(state["progress"])
    continue_logged_counters(progress, path.parent.parent)
    counters = state["counters"]
    weights_version = int(counters["weights_version"])
    schedule.load_state_dict(counters, progress.env_steps)
    safest.load_state_dict(state.get("safest"))
    print(f"resumed from {path}: {dqn.updates} updates, {progress.env_steps} env steps, {progress.episodes} "
          f"episodes, weights v{weights_version}, stage {schedule.current.stage}", flush=True)
    return weights_version


def continue_logged_counters(progress: Progress, run_dir: Path) -> None:
    """Continue the env-step, episode and time counters from where the run's logs end, where that is past
    the checkpoint: a killed session went on counting (and logging) after its last checkpoint, and those
    env steps and episodes happened, so no counter goes backwards in metrics.jsonl or episodes.jsonl."""
    metrics, episodes = _last_record(run_dir / "metrics.jsonl"), _last_record(run_dir / "episodes.jsonl")
    progress.env_steps_offset = int(max(progress.env_steps_offset, _count(metrics, "env_steps"),
                                        _count(episodes, "env_steps")))
    progress.episodes = int(max(progress.episodes, _count(metrics, "episodes"), _count(episodes, "episode")))
    progress.elapsed_offset_s = max(progress.elapsed_offset_s, _count(metrics, "time_s"), _count(episodes, "time_s"))


def _last_record(path: Path, tail_bytes: int = 1 << 16) -> dict:
    """The last complete JSON line of a JSON-lines file ({} if there is none): read from its end only."""
    try:
        with open(path, "rb") as f:
            f.seek(max(0, f.seek(0, os.SEEK_END) - tail_bytes))
            lines = f.read().splitlines()
    except OSError:
        return {}
    for line in reversed(lines):
        try:
            record = json.loads(line)
        except ValueError:
            continue  # cut short by the kill, or the partial first line of the tail
        if isinstance(record, dict):
            return record
    return {}


def _count(record: dict, key: str) -> int | float:
    """`record[key]` where it is a finite, non-negative number, else 0."""
    value = record.get(key)
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value >= 0
    return value if ok else 0

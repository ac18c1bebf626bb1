"""Helpers of the fault suite: real processes, real zenoh, SIGKILL, counters read back over the wire.

    proc = Proc.start("replay", module("replay", "--run-id", run, ...), tmp_path)
    wait_for(lambda: ..., 30, "replay up", procs=[proc])     # fails early with the log if proc dies
    proc.kill()                                               # SIGKILL, reaped
    with connected_session(endpoint, credentials=creds) as session: ...  # a client of the run, as an observer

Nothing here sleeps to hide a race: every wait polls a condition with a deadline.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from common import wire
from common.config import ZenohConfig
from common.keys import Keys
from common.transport import close_session, free_loopback_endpoint, open_run_session, open_session
from learner.progress import read_jsonl

PY = sys.executable
# Small, fast settings every fault test shares (the observation layout stays the static stage's).
SMALL = ["--set", "actor.num_envs=2", "--set", "network.hidden=[32,32]", "--set", "learner.weights_every=10",
         "--set", "actor.ack_timeout_s=1.0"]
RUN_CONNECT_TIMEOUT_S = 60.0  # a learner starting up on a loaded machine may take this long to listen


def module(name: str, *args: str) -> list[str]:
    """argv of `python -m <name> args...`."""
    return [PY, "-m", name, *args]


@dataclass
class Proc:
    """A child process whose stdout+stderr go to `<log_dir>/<name>.log`."""

    name: str
    argv: list[str]
    log_path: Path
    popen: subprocess.Popen
    prefix: list[str] = field(default_factory=list)

    @classmethod
    def start(cls, name: str, argv: list[str], log_dir: Path, prefix: list[str] | None = None) -> Proc:
        log_dir.mkdir(parents=True, exist_ok=True)
        log_path = log_dir / f"{name}.log"
        with open(log_path, "ab") as log:
            popen = subprocess.Popen([*(prefix or []), *argv], stdout=log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, env=dict(os.environ, PYTHONUNBUFFERED="1"))
        return cls(name, argv, log_path, popen, list(prefix or []))

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def text(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def tail(self, n: int = 40) -> str:
        return "\n".join(self.text().splitlines()[-n:])

    def kill(self) -> None:
        """SIGKILL and reap."""
        if self.alive():
            self.popen.send_signal(signal.SIGKILL)
        self.popen.wait(10)

    def stop(self, timeout: float = 20.0) -> int:
        """SIGTERM (a clean stop), SIGKILL after `timeout`; returns the exit code."""
        if self.alive():
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(10)
        return self.popen.returncode

    def restart(self) -> Proc:
        """The same command again (appends to the same log)."""
        return Proc.start(self.name, self.argv, self.log_path.parent, self.prefix)


def stop_all(procs: list[Proc]) -> None:
    """SIGTERM every live one, then wait; used in finally blocks."""
    for p in procs:
        if p.alive():
            p.popen.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.popen.wait(20)
        except subprocess.TimeoutExpired:
            p.kill()


def wait_for(condition: Callable[[], object], timeout: float, what: str, procs: list[Proc] = (),
             interval: float = 0.1):
    """Poll `condition` until it returns a truthy value (returned); fail after `timeout` s or when a proc dies."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        for p in procs:
            if not p.alive():
                raise AssertionError(f"{p.name} exited with {p.popen.returncode} while waiting for {what}:\n{p.tail()}")
        if time.monotonic() > deadline:
            logs = "\n".join(f"--- {p.name}:\n{p.tail(15)}" for p in procs)
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}\n{logs}")
        time.sleep(interval)


def last_updates(run_dir: Path) -> int:
    """The learner's update counter in its newest metrics.jsonl record (0 when none yet)."""
    records = read_jsonl(run_dir / "metrics.jsonl")
    return records[-1]["updates"] if records else 0


def child_pids(ppid: int) -> dict[int, list[str]]:
    """pid -> argv of the live direct children of `ppid` (from /proc)."""
    out = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            parent = int(stat.rsplit(")", 1)[1].split()[1])
            if parent != ppid or stat.rsplit(")", 1)[1].split()[0] == "Z":
                continue
            out[int(entry)] = Path(f"/proc/{entry}/cmdline").read_bytes().decode(errors="replace").split("\0")
        except (OSError, ValueError, IndexError):
            continue
    return out


def find_child(ppid: int, *needles: str) -> int | None:
    """The pid of the child of `ppid` whose argv holds `needles` as consecutive arguments."""
    n = list(needles)
    for pid, argv in child_pids(ppid).items():
        if any(argv[i:i + len(n)] == n for i in range(len(argv))):
            return pid
    return None


def pid_alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def rss_bytes(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    return 0


@contextlib.contextmanager
def connected_session(*connect: str, credentials: str | Path = "", role: str = "observer",
                      **zenoh_fields) -> Iterator[zenoh.Session]:
    """A session of the test connected to `connect`, closed on exit: with `credentials` (the run's file), a
    client logged in to the learner's router as `role` (waiting up to a minute for a learner starting up);
    without, a plain peer."""
    zcfg = ZenohConfig(connect=list(connect), **zenoh_fields)
    if credentials:
        zcfg = dataclasses.replace(zcfg, credentials=str(credentials), connect_timeout_s=RUN_CONNECT_TIMEOUT_S)
        session = open_run_session(zcfg, role)
    else:
        session = open_session(zcfg)
    try:
        yield session
    finally:
        close_session(session)


class Latest:
    """Subscribes to a key expression and keeps the latest decoded message per key, plus counts.

    The callback only decodes and stores (no zenoh calls, no blocking).
    """

    def __init__(self, session: zenoh.Session, key: str, kind: type, run: str):
        self.kind, self.run = kind, run
        self.latest: dict[str, object] = {}
        self.history: list[tuple[float, str, object]] = []
        self.rejected = 0
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            message = wire.decode(sample.payload.to_bytes(), self.kind, self.run)
        except wire.WireError:
            with self._lock:
                self.rejected += 1
            return
        with self._lock:
            self.latest[str(sample.key_expr)] = message
            self.history.append((time.monotonic(), str(sample.key_expr), message))

    def get(self, key: str):
        with self._lock:
            return self.latest.get(key)

    def since(self, t: float) -> list[tuple[float, str, object]]:
        with self._lock:
            return [h for h in self.history if h[0] >= t]

    def close(self) -> None:
        self._sub.undeclare()


class LivelinessLog:
    """Every liveliness PUT/DELETE under a key expression, with the monotonic time it arrived."""

    def __init__(self, session: zenoh.Session, key: str):
        self.events: list[tuple[float, str, str]] = []
        self._lock = threading.Lock()
        self._sub = session.liveliness().declare_subscriber(key, self._on_sample, history=True)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        kind = "put" if sample.kind == zenoh.SampleKind.PUT else "delete"
        with self._lock:
            self.events.append((time.monotonic(), str(sample.key_expr), kind))

    def seen(self, key_suffix: str, kind: str, after: float = 0.0) -> float | None:
        """Time of the first `kind` event at or after `after` on a token whose key, less its holder's zid
        (`alive/<role>/<ident>/<zid>`), ends in `key_suffix`."""
        with self._lock:
            for t, key, k in self.events:
                if k == kind and key.rpartition("/")[0].endswith(key_suffix) and t >= after:
                    return t
        return None

    def close(self) -> None:
        self._sub.undeclare()


def announce_actor(session: zenoh.Session, keys: Keys, ident: str) -> zenoh.LivelinessToken:
    """The token an actor process holds, for a test session that sends chunks as actor `ident`: the
    replay takes chunks only from the incarnations (session zids) such tokens announce."""
    return session.liveliness().declare_token(keys.alive("actor", ident, str(session.zid())))


def alive_role(keys: Keys, role: str) -> str:
    """The liveliness pattern of every process of `role` (only tests watch a single role)."""
    return keys.alive_role(role)


def test_chunk_payload(rng: np.random.Generator, obs_size: int, k: int = 50) -> wire.Chunk:
    """A valid chunk of K transitions over K+2 observations (what an actor with n=2 sends), not yet stamped.
    Its values are plausible for the default config (every input's range holds [0.2, 3], a bootstrapped
    2-step transition's reward range [-1, 0])."""
    obs = rng.uniform(0.2, 3.0, size=(k + 2, obs_size)).astype(np.float32)
    return wire.Chunk(
        actor="", seq=0, weights_version=-1, obs=obs, obs_index=np.arange(k, dtype=np.int32),
        next_obs_index=np.arange(2, k + 2, dtype=np.int32),
        action=rng.integers(0, 7, size=k).astype(np.int64), reward=rng.uniform(-1.0, 0.0, size=k).astype(np.float32),
        discount=np.full(k, 0.99**2, dtype=np.float32),
    )


test_chunk_payload.__test__ = False  # a helper, not a pytest test


def make_certs(directory: Path, name: str = "ca") -> dict[str, Path]:
    """A CA (`name`) and one peer certificate it signed (SAN IP 127.0.0.1, localhost), made with openssl."""
    directory.mkdir(parents=True, exist_ok=True)
    ca_key, ca_crt = directory / f"{name}.key", directory / f"{name}.crt"
    key, csr, crt = directory / f"{name}-peer.key", directory / f"{name}-peer.csr", directory / f"{name}-peer.crt"
    ext = directory / f"{name}-ext.cnf"
    ext.write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\nbasicConstraints=CA:FALSE\n"
                   "keyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth,clientAuth\n")

    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], check=True, capture_output=True)

    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(ca_key), "-out", str(ca_crt), "-days", "2",
        "-subj", f"/CN=arenaz test {name}", "-addext", "basicConstraints=critical,CA:TRUE",
        "-addext", "keyUsage=critical,keyCertSign,cRLSign")
    run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out", str(csr), "-subj", "/CN=localhost")
    run("x509", "-req", "-in", str(csr), "-CA", str(ca_crt), "-CAkey", str(ca_key), "-CAcreateserial",
        "-out", str(crt), "-days", "2", "-extfile", str(ext))
    return {"ca": ca_crt, "cert": crt, "key": key}


__all__ = ["PY", "RUN_CONNECT_TIMEOUT_S", "SMALL", "Latest", "LivelinessLog", "Proc", "alive_role", "announce_actor",
           "child_pids",
           "connected_session", "find_child", "free_loopback_endpoint", "last_updates", "make_certs", "module",
           "pid_alive", "read_jsonl", "rss_bytes", "stop_all", "test_chunk_payload", "wait_for"]

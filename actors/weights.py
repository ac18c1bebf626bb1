"""Follow the learner's weights broadcast without ever blocking the simulation.

`WeightsFollower` subscribes to the run's `weights` key with a callback that only stores the latest
payload bytes (latest-only: an older undecoded payload is overwritten). A
background thread decodes and validates them (run, schema, layout, hidden widths, array names and
shapes; the wire decoder already checks dtypes and finiteness) and keeps the newest valid version.
At start, and every few seconds until the first weights arrive, it also queries `weights/latest`
(the learner's queryable for late joiners, e.g. an actor restarted after a crash).

The actor calls `poll()` between steps: it returns a newer `wire.Weights` if one was accepted since
the last call, else None, and never blocks. Bad payloads are dropped, counted by reason, and logged.

Versions advance by plausible steps only. Within one learner incarnation a version is adopted when it
is newer than the newest one and at most VERSION_SLACK + R x (seconds since that one was adopted)
beyond it, R = `learner.max_updates_per_s / learner.weights_every` (`max_versions_per_s`): the most
versions a learner can publish. A version beyond is dropped ("version_jump"), so one forged version
of 2^62 cannot make every real update look stale. An incarnation is the learner's liveliness token
(`alive/learner/0/<zid>`, learner/broadcast.py): a new token key, or the token coming back after it
vanished, is a new learner, whose first version is adopted whatever it is (a resumed run restarts
from its checkpoint's version), as is the very first version this follower sees.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Mapping

import zenoh

from actors.latest import LatestFollower
from common import wire
from common.arena.observation import ObservationLayout
from common.config import Config
from common.keys import Keys
from common.transport import undeclare

log = logging.getLogger(__name__)

LATEST_RETRY_S = 3.0  # ask weights/latest again this often until some weights arrived
VERSION_SLACK = 10  # versions beyond the rate bound still adopted: broadcasts queued in transit arrive together


def max_versions_per_s(config: Config) -> float:
    """The most weights versions per second a learner of `config` can publish."""
    return config.learner.max_updates_per_s / config.learner.weights_every


class WeightsFollower(LatestFollower[wire.Weights]):
    """Receives `wire.Weights` for one run and hands the newest valid version to `poll()`.

    Args:
        session: an open zenoh session (not closed here; call `close()` before closing it).
        keys: the run's keys (`weights`, `weights/latest`).
        run: the run id messages must carry.
        layout: the observation layout the actor's network was built for.
        expected_shapes: state-dict name -> shape of the actor's network; None skips that check.
        hidden: the hidden widths the actor's network has; None skips that check.
        query_latest: ask `weights/latest` at start (late joiner).
        versions_per_s: the most versions per second the learner publishes (`max_versions_per_s`).
    """

    def __init__(self, session: zenoh.Session, keys: Keys, run: str, layout: ObservationLayout | str,
                 expected_shapes: Mapping[str, tuple[int, ...]] | None = None, hidden: list[int] | None = None,
                 query_latest: bool = True, versions_per_s: float = max_versions_per_s(Config())):
        super().__init__("weights")
        self._session = session
        self._keys = keys
        self._run = run
        self._layout = layout.name if isinstance(layout, ObservationLayout) else str(layout)
        self._shapes = {k: tuple(v) for k, v in expected_shapes.items()} if expected_shapes is not None else None
        self._hidden = [int(h) for h in hidden] if hidden is not None else None
        self._query_latest = query_latest
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._raw: bytes | None = None  # latest undecoded payload from the subscriber
        self._newest_version = -1  # newest version accepted (polled or not)
        self._newest_at = 0.0  # when it was accepted (monotonic seconds)
        self._versions_per_s = float(versions_per_s)
        self._incarnation = 0  # learner incarnations seen so far (new learner tokens)
        self._adopted_in = -1  # the incarnation the newest version was accepted in
        self._learner_token: str | None = None  # the key of the learner's token while it is present
        self.stale = 0  # valid, but not newer than what we already have
        self._tokens = session.liveliness().declare_subscriber(keys.alive_of("learner", "0"), self._on_token,
                                                               history=True)
        self._subscriber = session.declare_subscriber(keys.weights, self._on_sample)
        self._thread = threading.Thread(target=self._work, name="weights-follower", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Undeclare the subscriber and stop the decoding thread (before the session is closed)."""
        self._stop.set()
        self._wake.set()
        undeclare(self._subscriber, self._tokens)
        self._thread.join(5.0)

    # ---- internals ----------------------------------------------------------------------
    def _on_token(self, sample: zenoh.Sample) -> None:
        # A zenoh callback: a learner token appeared (a new incarnation unless it is the present one) or went.
        key = str(sample.key_expr)
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT and key != self._learner_token:
                self._learner_token = key
                self._incarnation += 1
            elif sample.kind == zenoh.SampleKind.DELETE and key == self._learner_token:
                self._learner_token = None

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # A zenoh callback: only store the bytes and wake the worker, nothing else.
        data = sample.payload.to_bytes()
        with self._lock:
            self._raw = data
        self._wake.set()

    def _work(self) -> None:
        next_query = 0.0
        while not self._stop.is_set():
            if self._query_latest and self._newest_version < 0 and time.monotonic() >= next_query:
                self._ask_latest()
                next_query = time.monotonic() + LATEST_RETRY_S
            self._wake.wait(0.5)
            self._wake.clear()  # cleared before reading: a payload stored after this wakes us again
            with self._lock:
                data, self._raw = self._raw, None
            if data is not None:
                self.offer(data)

    def _ask_latest(self) -> None:
        try:
            replies = self._session.get(self._keys.weights_latest, timeout=2.0)
            for reply in replies:
                if self._stop.is_set():
                    break
                if reply.ok is not None:
                    self.offer(reply.ok.payload.to_bytes())
        except Exception as e:  # session closing, transport error: the subscriber still works
            log.debug("weights/latest query failed: %s", e)

    def offer(self, data: bytes) -> bool:
        """Decode and validate one payload; True if it became the newest version. Thread-safe."""
        try:
            w = wire.decode(data, wire.Weights, self._run)
            self._validate(w)
        except wire.WireError as e:
            self.reject(e.reason, str(e))
            return False
        now = time.monotonic()
        with self._lock:
            restart = self._adopted_in != self._incarnation  # a new learner (or the first weights)
            if not restart and w.version <= self._newest_version:
                self.stale += 1
                return False
            most = self._newest_version + VERSION_SLACK + self._versions_per_s * (now - self._newest_at)
            jump = not restart and w.version > most
            if not jump:
                self._newest_version, self._newest_at, self._adopted_in = w.version, now, self._incarnation
                self._ready = w
        if jump:
            self.reject("version_jump", f"version {w.version} after {self._newest_version}: at most {most:.0f} "
                                        f"can have been published since")
            return False
        return True

    def _validate(self, w: wire.Weights) -> None:
        if w.layout != self._layout:
            raise wire.WireError("layout", f"weights for layout {w.layout!r}, this actor uses {self._layout!r}")
        if self._hidden is not None and list(w.hidden) != self._hidden:
            raise wire.WireError("hidden", f"weights for hidden widths {w.hidden}, this actor has {self._hidden}")
        if self._shapes is not None:
            if set(w.state) != set(self._shapes):
                missing = sorted(set(self._shapes) - set(w.state))
                extra = sorted(set(w.state) - set(self._shapes))
                raise wire.WireError("shape", f"weights names differ: missing {missing[:4]}, unexpected {extra[:4]}")
            for name, shape in self._shapes.items():
                if tuple(w.state[name].shape) != shape:
                    raise wire.WireError("shape", f"weights {name} has shape {w.state[name].shape}, expected {shape}")

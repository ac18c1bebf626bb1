"""Batch prefetching: a thread keeps training batches ready so the learner never waits on the network.

The thread queries `replay/sample` with a `SampleRequest(batch_size, num_batches)` and puts each
returned batch, converted to torch tensors (pinned when training on CUDA), into a bounded queue.

Queue policy: **block**. When `max_prefetch` batches are waiting, the thread waits for the learner
to take one; nothing is dropped and memory stays bounded by `max_prefetch + batches_per_request`
batches.

Replies it handles:
  - `ok`: batches, queued;
  - `wait`: the replay service is below its minimum size or its sample-to-insert limit; back off a
    little (doubling from 10 ms up to 0.5 s) and ask again;
  - no reply within the timeout (replay down or restarting): keep asking every 0.5 s and report the
    state "waiting for replay" (`seconds_without_reply` tells the learner how long);
  - a reply that fails validation: dropped and counted in `rejected`;
  - a reply from a session that does not hold the replay's liveliness token (`common/holders.py`):
    dropped and counted in `from_strangers`, whatever it says ("ok" or "wait").
"""

from __future__ import annotations

import logging
import queue
import threading
import time

import torch
import zenoh

from common import wire
from common.holders import TokenHolders, replier_zid
from learner.dqn import TensorBatch

log = logging.getLogger(__name__)


class BatchPrefetcher:
    """A background thread that fills a bounded queue of `TensorBatch`es from replay/sample.

    `start()` it, `get(timeout)` batches, `stop()` it (joins the thread). `rejected` counts the
    replies dropped; `state` is a short human-readable status.
    """

    def __init__(
        self,
        session,
        keys,
        run: str,
        batch_size: int,
        batches_per_request: int,
        max_prefetch: int,
        *,
        obs_size: int | None = None,
        device: str | torch.device = "cpu",
        query_timeout_s: float = 5.0,
    ) -> None:
        self.session = session
        self.keys = keys
        self.run = run
        self.batch_size = batch_size
        self.batches_per_request = max(1, batches_per_request)
        self.obs_size = obs_size
        self.device = torch.device(device)
        self.query_timeout_s = query_timeout_s
        self._queue: queue.Queue[TensorBatch] = queue.Queue(maxsize=max(1, max_prefetch))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="batch-prefetcher", daemon=True)
        self._request_id = 0
        self.rejected = 0
        self.from_strangers = 0
        self._replay = TokenHolders(session, keys, "replay", "0")
        self.state = "starting"
        self._last_reply = time.monotonic()

    # ---- learner side ---------------------------------------------------------------------
    def start(self) -> BatchPrefetcher:
        self._thread.start()
        return self

    def get(self, timeout: float | None = None) -> TensorBatch | None:
        """The next batch on the learner's device, or None if none arrived within `timeout`."""
        try:
            batch = self._queue.get(timeout=timeout) if timeout else self._queue.get_nowait()
        except queue.Empty:
            return None
        return batch.to(self.device, non_blocking=True)

    def ready(self) -> int:
        return self._queue.qsize()

    @property
    def seconds_without_reply(self) -> float:
        """Seconds since the replay service last answered (ok or wait)."""
        return time.monotonic() - self._last_reply

    def stop(self, timeout: float = 10.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
        self._replay.close()

    # ---- the thread -----------------------------------------------------------------------
    def _run(self) -> None:
        backoff = 0.01
        while not self._stop.is_set():
            try:
                outcome = self._request_once()
            except Exception as e:  # a zenoh error must not kill the thread: report, retry
                log.warning("sample request failed: %s", e)
                outcome = "error"
            if outcome == "ok":
                backoff = 0.01
            elif outcome == "wait":
                self._stop.wait(backoff)
                backoff = min(0.5, backoff * 2)
            else:  # no reply / rejected / error: the replay service may be (re)starting
                self._stop.wait(0.5)

    def _request_once(self) -> str:
        self._request_id += 1
        request = wire.SampleRequest(
            batch_size=self.batch_size, num_batches=self.batches_per_request, request_id=self._request_id
        )
        payload = wire.encode(request, self.run)
        # every reply, not one per key: a stranger's must not displace the replay's (consolidation)
        replies = self.session.get(self.keys.replay_sample, payload=payload, timeout=self.query_timeout_s,
                                   consolidation=zenoh.ConsolidationMode.NONE)
        got_reply = False
        outcome = "no_reply"
        for reply in replies:
            if reply.ok is None:
                self.rejected += 1
                log.warning("replay/sample answered an error: %r", _err_text(reply))
                continue
            if not self._replay.holds(replier_zid(reply)):
                self.from_strangers += 1
                if self.from_strangers <= 10 or self.from_strangers % 1000 == 0:
                    log.warning("dropped a replay/sample reply from %s, which holds no replay token (so far: %d)",
                                replier_zid(reply) or "an unnamed session", self.from_strangers)
                continue
            got_reply = True
            try:
                message = wire.decode(reply.ok.payload.to_bytes(), wire.Batches, self.run, obs_size=self.obs_size)
            except wire.WireError as e:
                self.rejected += 1
                log.warning("rejected a replay/sample reply: %s", e)
                outcome = "rejected"
                continue
            if message.request_id != request.request_id:
                self.rejected += 1
                log.warning("dropped a reply to request %s (expected %s)", message.request_id, request.request_id)
                continue
            if message.status == "wait":
                self.state = f"replay says wait ({message.reason})" if message.reason else "replay says wait"
                outcome = "wait"
                continue
            for batch in message.batches:
                if not self._enqueue(TensorBatch.from_arrays(batch, pin=self.device.type == "cuda")):
                    return "stopped"
            self.state = "ok"
            outcome = "ok"
        if got_reply:
            self._last_reply = time.monotonic()
        else:
            self.state = "waiting for replay"
        return outcome

    def _enqueue(self, batch: TensorBatch) -> bool:
        """Blocking put (the queue policy), interruptible by stop()."""
        while not self._stop.is_set():
            try:
                self._queue.put(batch, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False


def _err_text(reply) -> str:
    try:
        return reply.err.payload.to_bytes().decode("utf-8", "replace")
    except Exception:
        return "?"

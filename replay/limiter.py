"""The sample-to-insert rate limiter (Reverb's `SampleToInsertRatio`).

With `inserted` transitions stored so far, `sampled` transitions handed out so far and the
buffer holding `size` transitions, a request for `n` more transitions is allowed iff

    size >= min_size   and   sampled + n <= samples_per_insert * inserted + tolerance

so the learner cannot replay a trickle of data more than `samples_per_insert` times over (plus
`tolerance` transitions of slack, which lets it start and absorbs bursts); otherwise the learner
waits ("wait" reply). `samples_per_insert <= 0` turns the ratio check off (only min_size remains).

The other side is optional (`replay.limit_inserts`). Off, inserts are never held: the actors run
as fast as they can, and on a machine where they share the cores with the learner, whatever they
make beyond what the learner samples is CPU taken from the learner. On, once the buffer holds
min_size transitions and the actors' lead over the learner,

    lead = samples_per_insert * inserted - sampled,

exceeds `tolerance`, each ack asks its actor to wait `hold_s` before its next chunk: the time the
learner needs, at its current sample rate, to sample the lead beyond the tolerance away (at most
`wire.MAX_HOLD_S`; the next ack asks again). The chunk itself is stored: nothing is resent or lost,
and a learner that stopped sampling leaves the actors waiting `MAX_HOLD_S` per chunk, not stuck. The
ratio then holds from both sides, as Reverb's does, by pausing actors instead of blocking a thread.
"""

from __future__ import annotations

from common.wire import MAX_HOLD_S

MIN_SAMPLE_RATE = 1.0  # [transitions/s] below this the learner counts as not sampling: the longest hold


class SampleToInsertLimiter:
    """Decides whether a sample request may be served now, and how long an insert holds its actor back;
    the counters live in the buffer."""

    def __init__(self, samples_per_insert: float, min_size: int, tolerance: float, limit_inserts: bool = False):
        if min_size < 0 or tolerance < 0:
            raise ValueError("min_size and tolerance must be >= 0")
        self.samples_per_insert = float(samples_per_insert)
        self.min_size = int(min_size)
        self.tolerance = float(tolerance)
        self.limit_inserts = bool(limit_inserts) and self.samples_per_insert > 0

    def can_sample(self, n: int, *, size: int, inserted: int, sampled: int) -> tuple[bool, str]:
        """(True, "") when `n` transitions may be sampled now, else (False, reason)."""
        if size < self.min_size:
            return False, f"replay holds {size} transitions, sampling starts at {self.min_size}"
        if self.samples_per_insert > 0:
            allowed = self.samples_per_insert * inserted + self.tolerance
            if sampled + n > allowed:
                return False, (f"sample-to-insert limit: {sampled} + {n} sampled > "
                               f"{self.samples_per_insert:g} x {inserted} inserted + {self.tolerance:g}")
        return True, ""

    def hold_s(self, *, size: int, inserted: int, sampled: int, sample_rate: float) -> float:
        """Seconds the actor of the chunk just stored should wait before its next one (0 = none)."""
        if not self.limit_inserts or size < self.min_size:
            return 0.0
        excess = self.samples_per_insert * inserted - sampled - self.tolerance
        if excess <= 0:
            return 0.0
        if not sample_rate >= MIN_SAMPLE_RATE:  # also NaN
            return MAX_HOLD_S
        return min(MAX_HOLD_S, excess / sample_rate)

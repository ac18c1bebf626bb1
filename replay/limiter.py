"""The sample-to-insert rate limiter (Reverb's `SampleToInsertRatio`, one-sided).

With `inserted` transitions stored so far, `sampled` transitions handed out so far and the
buffer holding `size` transitions, a request for `n` more transitions is allowed iff

    size >= min_size   and   sampled + n <= samples_per_insert * inserted + tolerance

so the learner cannot replay a trickle of data more than `samples_per_insert` times over (plus
`tolerance` transitions of slack, which lets it start and absorbs bursts). Unlike Reverb, inserts
are never blocked: actors must not stall on the learner, the learner waits instead ("wait" reply).
`samples_per_insert <= 0` turns the ratio check off (only min_size remains).
"""

from __future__ import annotations


class SampleToInsertLimiter:
    """Decides whether a sample request may be served now; the counters live in the buffer."""

    def __init__(self, samples_per_insert: float, min_size: int, tolerance: float):
        if min_size < 0 or tolerance < 0:
            raise ValueError("min_size and tolerance must be >= 0")
        self.samples_per_insert = float(samples_per_insert)
        self.min_size = int(min_size)
        self.tolerance = float(tolerance)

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


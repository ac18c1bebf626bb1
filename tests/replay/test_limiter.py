"""SampleToInsertLimiter: min size, then sampled + n <= spi * inserted + tolerance; with limit_inserts,
the hold an ack asks of an actor whose inserts run ahead."""


import pytest

from common.wire import MAX_HOLD_S
from replay.limiter import SampleToInsertLimiter


def test_nothing_before_min_size():
    limiter = SampleToInsertLimiter(samples_per_insert=8, min_size=64, tolerance=1000)
    ok, reason = limiter.can_sample(1, size=63, inserted=63, sampled=0)
    assert not ok and "64" in reason
    assert limiter.can_sample(1, size=64, inserted=64, sampled=0) == (True, "")


def test_ratio_formula_boundary():
    limiter = SampleToInsertLimiter(samples_per_insert=4, min_size=10, tolerance=100)
    # allowed = 4 * 1000 + 100 = 4100
    assert limiter.can_sample(100, size=1000, inserted=1000, sampled=4000)[0]
    ok, reason = limiter.can_sample(101, size=1000, inserted=1000, sampled=4000)
    assert not ok and "sample-to-insert" in reason
    # inserts since then open the gate again (size may stay at capacity: FIFO eviction)
    assert limiter.can_sample(101, size=1000, inserted=1026, sampled=4000)[0]


def test_ratio_off_keeps_min_size():
    limiter = SampleToInsertLimiter(samples_per_insert=0, min_size=5, tolerance=0)
    assert limiter.can_sample(10**9, size=5, inserted=5, sampled=10**12)[0]
    assert not limiter.can_sample(1, size=4, inserted=4, sampled=0)[0]


def test_invalid_settings():
    with pytest.raises(ValueError):
        SampleToInsertLimiter(samples_per_insert=1, min_size=-1, tolerance=0)


def test_inserts_are_never_held_unless_asked():
    limiter = SampleToInsertLimiter(samples_per_insert=8, min_size=10, tolerance=100)
    assert limiter.hold_s(size=10**6, inserted=10**6, sampled=0, sample_rate=0.0) == 0.0


def test_a_lead_beyond_the_tolerance_holds_the_actor_until_sampling_catches_up():
    limiter = SampleToInsertLimiter(samples_per_insert=4, min_size=10, tolerance=100, limit_inserts=True)
    # lead = 4 * 100 - 300 = 100: at the tolerance, no hold
    assert limiter.hold_s(size=100, inserted=100, sampled=300, sample_rate=1000.0) == 0.0
    # lead 4 * 100 - 200 = 200, 100 beyond the tolerance: 0.1 s at 1000 sampled/s
    assert limiter.hold_s(size=100, inserted=100, sampled=200, sample_rate=1000.0) == pytest.approx(0.1)
    # a learner that samples nothing (or an unknown rate) holds for the longest, never forever
    assert limiter.hold_s(size=100, inserted=100, sampled=0, sample_rate=0.0) == MAX_HOLD_S
    assert limiter.hold_s(size=100, inserted=100, sampled=0, sample_rate=float("nan")) == MAX_HOLD_S
    assert limiter.hold_s(size=100, inserted=10**6, sampled=0, sample_rate=1e3) == MAX_HOLD_S


def test_no_hold_before_the_learner_may_sample():
    limiter = SampleToInsertLimiter(samples_per_insert=4, min_size=1000, tolerance=0, limit_inserts=True)
    assert limiter.hold_s(size=999, inserted=999, sampled=0, sample_rate=0.0) == 0.0
    assert limiter.hold_s(size=1000, inserted=1000, sampled=0, sample_rate=0.0) == MAX_HOLD_S

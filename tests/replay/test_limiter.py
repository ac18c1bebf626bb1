"""SampleToInsertLimiter: min size, then sampled + n <= spi * inserted + tolerance."""


import pytest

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

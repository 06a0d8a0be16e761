"""SampleToInsertRatio: Reverb's formula, table-driven; simulated and threaded runs; waits and timeouts."""

from __future__ import annotations

import threading
import time

import pytest

from silo.distributed.rate_limiter import RateLimiterCancelled, RateLimiterTimeout, SampleToInsertRatio

SAMPLES = 100
"""Samples the threaded run draws before it stops."""


@pytest.mark.parametrize(
    ("spi", "min_size", "eb", "want"),
    [
        (2.0, 10, 4.0, (16.0, 24.0)),
        (0.5, 4, 1.0, (1.0, 3.0)),
        (32.0, 1, 32.0, (0.0, 64.0)),
        (1.0, 5, (3.0, 9.0), (3.0, 9.0)),
        (2.0, 10, 1.0, ValueError),  # error_buffer < max(1, spi)
        (0.5, 4, 0.9, ValueError),  # error_buffer < 1
        (1.0, 5, (6.0, 9.0), ValueError),  # min_diff above spi * min_size: sampling could never start
        (0.0, 5, 2.0, ValueError),
        (1.0, 0, 2.0, ValueError),
    ],
)
def test_limits(spi: float, min_size: int, eb: float | tuple[float, float], want: object) -> None:
    if want is ValueError:
        with pytest.raises(ValueError):
            SampleToInsertRatio(spi, min_size, eb)
    else:
        rl = SampleToInsertRatio(spi, min_size, eb)
        assert (rl.min_diff, rl.max_diff) == want


# spi=2, min_size=10, error_buffer=4: min_diff 16, max_diff 24.
@pytest.mark.parametrize(
    ("inserts", "samples", "sample_ok", "insert_ok"),
    [
        (0, 0, {1: False}, {1: True, 12: True, 13: False}),  # 12 inserts -> diff 24 = max_diff
        (9, 0, {1: False}, {1: True, 3: True, 4: False}),
        (10, 0, {1: True, 4: True, 5: False}, {1: True, 2: True, 3: False}),
        (12, 0, {8: True, 9: False}, {1: False}),  # diff 24: at max_diff
        (12, 8, {1: False}, {1: True, 4: True, 5: False}),  # diff 16: at min_diff
        (100, 180, {4: True, 5: False}, {2: True, 3: False}),  # diff 20
    ],
)
def test_can_sample_can_insert_table(
    inserts: int, samples: int, sample_ok: dict[int, bool], insert_ok: dict[int, bool]
) -> None:
    rl = SampleToInsertRatio(2.0, 10, 4.0)
    rl.load_state({"inserts": inserts, "samples": samples})
    assert {n: rl.can_sample(n) for n in sample_ok} == sample_ok
    assert {n: rl.can_insert(n) for n in insert_ok} == insert_ok
    brute_s = max([n for n in range(1, 300) if rl.can_sample(n)], default=0)
    brute_i = max([n for n in range(1, 300) if rl.can_insert(n)], default=0)
    assert (rl.sample_allowance(), rl.insert_allowance()) == (brute_s, brute_i)


def _simulate(
    spi: float, min_size: int, eb: float, insert_rate: int, sample_rate: int, ticks: int
) -> SampleToInsertRatio:
    """Each tick the actor tries `insert_rate` inserts and the learner `sample_rate` samples."""
    rl = SampleToInsertRatio(spi, min_size, eb)
    started = False
    for _ in range(ticks):
        for _ in range(insert_rate):
            if rl.can_insert(1):
                rl.record_insert(1)
            assert rl.diff <= rl.max_diff
        for _ in range(sample_rate):
            if rl.can_sample(1):
                assert rl.inserts >= min_size
                rl.record_sample(1)
                started = True
            if started:
                assert rl.min_diff <= rl.diff <= rl.max_diff
    return rl


@pytest.mark.parametrize(
    ("spi", "min_size", "eb", "insert_rate", "sample_rate"),
    [
        (4.0, 20, 8.0, 10, 1),  # fast inserts, slow samples: inserts get blocked
        (4.0, 20, 8.0, 1, 50),  # slow inserts, fast samples: samples get blocked
        (0.5, 8, 2.0, 7, 1),
        (0.5, 8, 2.0, 1, 3),
        (32.0, 5, 64.0, 3, 40),
        (1.0, 1, 1.0, 2, 2),
    ],
)
def test_ratio_held_within_error_buffer(
    spi: float, min_size: int, eb: float, insert_rate: int, sample_rate: int
) -> None:
    rl = _simulate(spi, min_size, eb, insert_rate, sample_rate, ticks=400)
    assert rl.samples > 0 and rl.inserts > min_size
    assert abs(rl.samples - spi * (rl.inserts - min_size)) <= eb
    # whichever side is faster is held back to the other's pace
    produced_s = spi * insert_rate
    if produced_s > sample_rate:
        assert rl.samples >= 0.9 * sample_rate * 400 - spi * min_size - eb
    else:
        assert rl.inserts >= 0.9 * insert_rate * 400


@pytest.mark.parametrize(
    ("insert_sleep_s", "sample_sleep_s", "blocked"), [(0.0, 0.001, "insert"), (0.002, 0.0, "sample")]
)
def test_threaded_run_keeps_ratio(insert_sleep_s: float, sample_sleep_s: float, blocked: str) -> None:
    """Two threads run until the learner has sampled `SAMPLES` items and the slower side's partner
    has been blocked at least once; the ratio holds throughout."""
    rl = SampleToInsertRatio(2.0, 5, 4.0)
    stop = threading.Event()
    worst = [0.0]

    def actor() -> None:
        while not stop.is_set():
            try:
                rl.wait_insert(1, timeout_s=0.05)
            except RateLimiterTimeout:
                continue
            rl.record_insert(1)
            time.sleep(insert_sleep_s)

    def learner() -> None:
        while not stop.is_set():
            try:
                rl.wait_sample(1, timeout_s=0.05)
            except RateLimiterTimeout:
                continue
            rl.record_sample(1)
            worst[0] = max(worst[0], abs(rl.samples - 2.0 * (rl.inserts - 5)))
            st = rl.stats()
            if st["samples"] >= SAMPLES and st[f"{blocked}_blocked"] > 0:  # a fixed amount of work, not a window
                stop.set()
            time.sleep(sample_sleep_s)

    threads = [threading.Thread(target=actor), threading.Thread(target=learner)]
    for t in threads:
        t.start()
    stop.wait(60)  # a guard against a hang only: the learner stops the run
    stop.set()
    for t in threads:
        t.join(5)
    st = rl.stats()
    assert st["samples"] > 10 and st["inserts"] > 5
    assert worst[0] <= 4.0 + 2.0  # one in-flight record of the other thread between check and read
    assert abs(rl.samples - 2.0 * (rl.inserts - 5)) <= 4.0
    assert st[f"{blocked}_blocked"] > 0 and st[f"{blocked}_wait_s"] > 0


def test_wait_sample_times_out() -> None:
    rl = SampleToInsertRatio(1.0, 3, 1.0)
    rl.record_insert(2)  # below min size
    t0 = time.monotonic()
    with pytest.raises(RateLimiterTimeout) as info:
        rl.wait_sample(1, timeout_s=0.1)
    elapsed = time.monotonic() - t0
    assert 0.1 <= info.value.waited_s <= elapsed < 0.5
    with pytest.raises(RateLimiterTimeout):
        rl.wait_sample(1, timeout_s=0)
    st = rl.stats()
    assert st["sample_timeouts"] == 2 and st["sample_blocked"] == 2 and st["sample_wait_s"] >= 0.1
    assert rl.wait_insert(1, timeout_s=0) == 0.0  # allowed at once: no wait


def test_wait_sample_wakes_on_insert_and_cancel() -> None:
    rl = SampleToInsertRatio(1.0, 3, 1.0)
    threading.Timer(0.05, rl.record_insert, args=(3,)).start()
    waited = rl.wait_sample(1, timeout_s=5.0)
    assert 0.04 <= waited < 2.0 and rl.stats()["sample_blocked"] == 1
    rl.record_sample(2)  # diff 1: min_diff is 2, so blocked again
    threading.Timer(0.05, rl.cancel).start()
    with pytest.raises(RateLimiterCancelled):
        rl.wait_sample(1, timeout_s=5.0)


def test_state_roundtrip() -> None:
    rl = SampleToInsertRatio(2.0, 10, 4.0)
    rl.record_insert(15)
    rl.record_sample(12)
    other = SampleToInsertRatio(2.0, 10, 4.0)
    other.load_state(rl.state())
    assert (other.inserts, other.samples, other.diff) == (15, 12, 18.0)
    assert other.can_sample(2) and not other.can_sample(3)

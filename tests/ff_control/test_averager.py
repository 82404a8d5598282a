"""The loop's moving-window average (ff_control.averager)."""

import numpy as np

from ff_control.averager import SampleAverager

PUSH = np.array([20.0, 0, 0, 0, 0, 0])


def _add(avg: SampleAverager, stamp: int, wrench, reduced=None) -> None:
    avg.add(stamp, np.asarray(wrench, float), np.zeros(6) if reduced is None else reduced)


def test_the_first_window_after_a_rest_holds_only_the_push():
    """Issue 16: the mean held the whole rest period, so the first step was a token one."""
    avg = SampleAverager()
    avg.want(10)
    avg.reset(0)
    for i in range(1000):                       # 2 s of rest at 500 Hz, no move: no reset
        _add(avg, i, np.zeros(6))
    for i in range(1000, 1009):
        _add(avg, i, PUSH)
    assert avg.snapshot().wrench_in_base[0] == 18.0   # 9 of the 10 samples push
    _add(avg, 1009, PUSH)
    mean = avg.snapshot()
    np.testing.assert_allclose(mean.wrench_in_base, PUSH)
    assert mean.count == 10 and mean.newest_stamp_ns == 1009


def test_after_a_reset_the_window_is_full_on_the_sample_that_completes_it():
    avg = SampleAverager()
    avg.want(3)
    for i in range(5):
        _add(avg, i, PUSH)
    assert avg.wait(0.0)
    avg.reset(100)                  # a move completed at 100: older samples are stale
    _add(avg, 99, -PUSH)            # taken before the move: not averaged, nor the newest
    assert avg.count == 0 and not avg.wait(0.0)
    _add(avg, 100, PUSH)
    _add(avg, 101, PUSH)
    assert not avg.full and not avg.wait(0.0)
    _add(avg, 102, 2 * PUSH)
    assert avg.full and avg.wait(0.0)
    snap = avg.snapshot()
    np.testing.assert_allclose(snap.wrench_in_base, PUSH * 4 / 3)
    np.testing.assert_allclose(snap.newest_in_base, 2 * PUSH)
    assert avg.window_newest_ns == 102


def test_the_window_length_follows_want_and_an_empty_window_reads_the_newest_sample():
    avg = SampleAverager()
    _add(avg, 1, PUSH)
    _add(avg, 2, -PUSH, reduced=np.ones(6))
    avg.reset(10)
    snap = avg.snapshot()
    assert snap.count == 0 and snap.last_stamp_ns == 2
    np.testing.assert_allclose(snap.wrench_in_base, -PUSH)
    np.testing.assert_allclose(snap.newest_reduced, np.ones(6))
    avg.want(4)
    for i in range(10, 20):
        _add(avg, i, PUSH * i)
    assert avg.count == 4
    np.testing.assert_allclose(avg.snapshot().wrench_in_base, PUSH * 17.5)
    avg.want(2)                     # shorter: keeps the newest two
    np.testing.assert_allclose(avg.snapshot().wrench_in_base, PUSH * 18.5)


def test_the_snapshot_is_the_mean_of_the_window_bit_for_bit_and_owns_its_arrays():
    """The snapshot (one stacked sum of 12-value rows) gives np.mean's values exactly, of
    the samples at or after the reset, the newest stamp first seen, in any stamp order."""
    rng = np.random.default_rng(16)
    for _ in range(300):
        window = int(rng.integers(1, 25))
        avg = SampleAverager()
        avg.want(window)
        kept: list[tuple[int, np.ndarray, np.ndarray]] = []
        after = 0
        for i in range(int(rng.integers(1, 60))):
            stamp = int(rng.integers(0, 600)) if rng.random() < 0.2 else 10 * i
            wrench = rng.normal(size=6) * 10.0 ** rng.uniform(-3, 3)
            reduced = rng.normal(size=6) * 10.0 ** rng.uniform(-3, 3)
            avg.add(stamp, wrench, reduced)
            if stamp >= after:
                kept = (kept + [(stamp, wrench.copy(), reduced.copy())])[-window:]
            wrench[:] = reduced[:] = np.nan         # the compensator reuses its buffers
            if rng.random() < 0.05:
                after = stamp
                avg.reset(after)
                kept = []
        mean = avg.snapshot()
        if not kept:
            assert mean.count == 0
            continue
        newest = max(kept, key=lambda s: s[0])
        assert mean.count == len(kept) and mean.newest_stamp_ns == newest[0]
        assert np.array_equal(mean.wrench_in_base, np.mean([s[1] for s in kept], axis=0))
        assert np.array_equal(mean.reduced_moments, np.mean([s[2] for s in kept], axis=0))
        assert np.array_equal(mean.newest_in_base, newest[1])
        mean.newest_in_base[:] = 0.0                 # a copy: the window is untouched
        assert np.array_equal(avg.snapshot().newest_in_base, newest[1])


def test_rows_added_from_a_reused_buffer_across_window_changes_average_bit_for_bit():
    """add_row copies the row (the sample path passes the compensator's buffer, rewritten
    on the next sample); the ring keeps the window oldest first across wrap-arounds,
    resets and want() growing or shrinking it: the mean is np.mean's, bit for bit."""
    rng = np.random.default_rng(17)
    for _ in range(200):
        window = int(rng.integers(1, 15))
        avg = SampleAverager(window)
        buffer = np.zeros(18)
        kept: list[tuple[int, np.ndarray]] = []
        after = 0
        last: tuple[int, np.ndarray] | None = None      # the newest stamp seen, its row
        for i in range(int(rng.integers(1, 80))):
            stamp = int(rng.integers(0, 800)) if rng.random() < 0.2 else 10 * i
            buffer[:] = rng.normal(size=18) * 10.0 ** rng.uniform(-3, 3)
            avg.add_row(stamp, buffer[6:])
            if last is None or stamp >= last[0]:
                last = (stamp, buffer[6:].copy())
            if stamp >= after:
                kept = (kept + [(stamp, buffer[6:].copy())])[-window:]
            buffer[:] = np.nan                       # the compensator's next sample
            roll = rng.random()
            if roll < 0.04:
                after = stamp
                avg.reset(after)
                kept = []
            elif roll < 0.12:
                window = int(rng.integers(1, 15))
                avg.want(window)
                kept = kept[-window:]
            assert avg.count == len(kept) and avg.full == (len(kept) == window)
        mean = avg.snapshot()
        if not kept:                # an empty window reads the newest sample seen
            assert mean.count == 0 and mean.last_stamp_ns == last[0]
            assert np.array_equal(mean.wrench_in_base, last[1][:6])
            assert np.array_equal(mean.newest_reduced, last[1][6:])
            continue
        rows = np.array([row for _, row in kept])
        newest = max(kept, key=lambda s: s[0])
        assert mean.count == len(kept) and mean.newest_stamp_ns == newest[0]
        assert np.array_equal(mean.wrench_in_base, np.mean(rows[:, :6], axis=0))
        assert np.array_equal(mean.reduced_moments, np.mean(rows[:, 6:], axis=0))
        assert np.array_equal(mean.newest_in_base, newest[1][:6])
        assert np.array_equal(mean.newest_reduced, newest[1][6:])
        assert avg.window_newest_ns == kept[-1][0]

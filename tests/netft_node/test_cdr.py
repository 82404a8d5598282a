"""The stamps of the rows one batch publishes (the packing itself: tests/ff_cdr)."""

from __future__ import annotations

from netft_node.cdr import row_stamps


def test_row_stamps_keep_the_batch_stamp_exact():
    now = 1_765_000_000_123_456_789                # an epoch time in ns: odd, not a float
    assert row_stamps(now, 1, 2e6) == [now]
    assert row_stamps(now, 3, 2e6) == [now - 4_000_000, now - 2_000_000, now]
    assert row_stamps(now, 2, 142857.14) == [now - 142857, now]
    assert row_stamps(now, 0, 2e6) == []

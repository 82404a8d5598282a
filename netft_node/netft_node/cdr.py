"""Header stamps of the averages one RDT batch publishes.

The wrench topics are published as serialized CDR packed by :mod:`ff_cdr` (one ``struct``
call per message, ``Publisher.publish(bytes)``); this module gives each published row its
stamp.
"""

from __future__ import annotations


def row_stamps(stamp_ns: int, count: int, period_ns: float) -> list[int]:
    """Header stamps [ns] of ``count`` averages completed by one batch, oldest first.

    The newest is ``stamp_ns`` exactly (when the batch was read: what consumers match a
    trace or a latency against), the older ones ``period_ns`` apart before it. Integer
    arithmetic on the stamp: a float of an epoch time in ns is only good to 256 ns.
    """
    return [int(stamp_ns) - int((count - 1 - j) * period_ns) for j in range(count)]

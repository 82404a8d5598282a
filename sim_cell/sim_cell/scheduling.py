"""The emulators' real-time threads: the devices they stand in for run on their own CPUs.

A real Net F/T box samples and sends on its own processor, and a real D71 reads its socket
in its own controller: neither waits for the PC's processes. In the simulated cell both
share the PC's cores, so a thread of theirs may be put on SCHED_FIFO (the ``*_priority``
parameters of sim_cell), above bringup's PC nodes at 10, where timing figures must not
carry a wait for a core that no real device has.
"""

from __future__ import annotations

import os


def run_at_fifo(priority: int) -> str:
    """Put the calling thread on SCHED_FIFO ``priority`` (1..99; 0: leave it as it is).

    Args:
        priority: the SCHED_FIFO priority; 0 or less leaves the thread's scheduling alone.

    Returns:
        What the thread runs at: "SCHED_FIFO N", "normal" or "normal (SCHED_FIFO N refused:
        why)" (no CAP_SYS_NICE or RLIMIT_RTPRIO, not Linux).
    """
    if priority <= 0:
        return "normal"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as err:   # no CAP_SYS_NICE / RLIMIT_RTPRIO, not Linux
        return f"normal (SCHED_FIFO {priority} refused: {getattr(err, 'strerror', err)})"
    return f"SCHED_FIFO {priority}"

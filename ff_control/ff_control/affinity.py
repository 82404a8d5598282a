"""Which CPU ff_control's threads run on (parameter ``pin_cpu``), and pinning them there.

ff_control is one process of Python and C++ threads handing each wrench sample along: a
Fast DDS receive thread wakes the executor thread, which may wake the goal thread, which
sends the Move goal through Fast DDS again. Spread over cores, each hand-over is a wake-up
on another core (an inter-processor interrupt, and a cold cache there); on one core the
woken thread runs when the waker blocks. In the latency bench (2000 cycles, SCHED_FIFO 10,
alternated with the unpinned code, load 4.6-6.8) the CPU per wrench sample in a goal went
from 416-454 to 350-388 µs and the goal thread's wake-ups from 3.5 to 1.2 per increment.

``pin_cpu``: ``""`` leaves the threads where the system puts them; ``"last"`` takes the
highest-numbered CPU the process may run on (the one the fewest other things default to);
a number names the CPU. A CPU the process may not run on is refused with the CPUs it may.
"""

from __future__ import annotations

import logging
import os

from ff_control.errors import ParameterError

log = logging.getLogger(__name__)

NOT_PINNED = ""
LAST = "last"


def check_setting(setting: str) -> str:
    """Return ``setting`` if it is a valid ``pin_cpu`` value (``""``, ``"last"``, a CPU
    number >= 0), else raise ParameterError (pure: no CPU is looked up)."""
    if setting in (NOT_PINNED, LAST) or (setting.isdigit() and setting.isascii()):
        return setting
    raise ParameterError(f"pin_cpu = {setting!r}: expected '' (not pinned), 'last' or a CPU "
                         "number >= 0")


def resolve(setting: str, allowed: set[int]) -> int | None:
    """The CPU ``setting`` names among the ``allowed`` ones; None when not pinned.

    Raises:
        ParameterError: an invalid setting, or a CPU not among ``allowed``.
    """
    check_setting(setting)
    if setting == NOT_PINNED:
        return None
    if not allowed:
        raise ParameterError("pin_cpu: the process may run on no CPU at all")
    cpu = max(allowed) if setting == LAST else int(setting)
    if cpu not in allowed:
        raise ParameterError(f"pin_cpu = {setting!r}: CPU {cpu} is not one this process may "
                             f"run on ({sorted(allowed)})")
    return cpu


def pin(setting: str) -> int | None:
    """Pin every thread of this process to the CPU ``setting`` names (see :func:`resolve`);
    threads started later inherit it from the thread that starts them.

    Returns:
        The CPU, or None when not pinned (nothing changed).

    Raises:
        ParameterError: an invalid setting, a CPU this process may not run on, or a thread
            the system refused to pin there (``sched_setaffinity``'s OSError, chained).
    """
    cpu = resolve(setting, os.sched_getaffinity(0))
    if cpu is None:
        return None
    done: set[int] = set()
    while True:     # again until none is new: a thread may start while the others are pinned
        tids = {int(t) for t in os.listdir("/proc/self/task")} - done
        if not tids:
            break
        for tid in tids:
            try:
                os.sched_setaffinity(tid, {cpu})
            except ProcessLookupError:
                pass        # it ended meanwhile
            except OSError as err:
                # The CPU went away under us (a cpuset changed since the check, EINVAL) or
                # the thread may not be moved (EPERM): a refusal to start, not a crash.
                raise ParameterError(
                    f"pin_cpu = {setting!r}: thread {tid} could not be pinned to CPU {cpu}: "
                    f"{err}") from err
            done.add(tid)
    log.info("pinned %d threads to CPU %d", len(done), cpu)
    return cpu

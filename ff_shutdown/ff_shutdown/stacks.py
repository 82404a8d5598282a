"""Every thread's stack on demand: a stuck node process says where it is stuck.

A node's main() calls :func:`enable_stack_dumps` first thing. From then on SIGUSR1
(:data:`DUMP_SIGNAL`) writes the stacks of all its threads to its stderr (the supervisor's
log of the child) and the process goes on; so do a fatal error (SIGSEGV, SIGABRT, ...) and
the time limit of :meth:`ff_shutdown.StopSignals.start_cleanup`. A supervisor that is about
to SIGKILL a child sends :data:`DUMP_SIGNAL` first (``ff_tools.processes.Child.stop``), so
the log of a hang ends with where each thread was. The dump is written by the C signal
handler of :mod:`faulthandler`: it works while the main thread waits on a lock or a join,
and with the GIL held by another thread.
"""

from __future__ import annotations

import faulthandler
import logging
import signal
import sys

_log = logging.getLogger(__name__)

#: The signal that asks a node process for its threads' stacks (and nothing else).
DUMP_SIGNAL = signal.SIGUSR1


def enable_stack_dumps(file=None) -> None:
    """Write every thread's stack to ``file`` (default: stderr) on :data:`DUMP_SIGNAL` and
    on a fatal error. Main thread, or any thread: the handler is process-wide."""
    out = sys.stderr if file is None else file
    faulthandler.enable(file=out, all_threads=True)
    faulthandler.register(DUMP_SIGNAL, file=out, all_threads=True, chain=False)


def join_or_dump(threads, timeout: float, file=None) -> list[str]:
    """Join each of ``threads``, at most ``timeout`` [s] each; name those still running.

    A thread still running afterwards is a stop that did not happen: a warning names it, and
    every thread's stack goes to ``file`` (default: stderr) once, so the log says where it
    waits (rather than a silent leftover until the process's own limit or a SIGKILL).

    Returns:
        The names of the threads still running (empty: all ended).
    """
    for thread in threads:
        thread.join(timeout)
    stuck = [t.name for t in threads if t.is_alive()]
    if stuck:
        _log.warning("thread(s) %s still running %.1f s after the stop; every thread's stack "
                     "follows", ", ".join(stuck), timeout)
        faulthandler.dump_traceback(file=sys.stderr if file is None else file,
                                    all_threads=True)
    return stuck

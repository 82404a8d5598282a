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
import signal
import sys

#: The signal that asks a node process for its threads' stacks (and nothing else).
DUMP_SIGNAL = signal.SIGUSR1


def enable_stack_dumps(file=None) -> None:
    """Write every thread's stack to ``file`` (default: stderr) on :data:`DUMP_SIGNAL` and
    on a fatal error. Main thread, or any thread: the handler is process-wide."""
    out = sys.stderr if file is None else file
    faulthandler.enable(file=out, all_threads=True)
    faulthandler.register(DUMP_SIGNAL, file=out, all_threads=True, chain=False)

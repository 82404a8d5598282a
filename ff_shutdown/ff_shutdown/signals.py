"""SIGINT and SIGTERM as a flag that a node's main loop polls, and a limit on its clean-up.

For the main() of a node whose own threads publish or wait outside the executor
(kawasaki_bridge's D71 I/O thread, ff_control's goal thread). There rclpy's signal handler
is not installed (``rclpy.init(..., signal_handler_options=SignalHandlerOptions.NO)``): it
would shut the context down at the signal, while such a thread still publishes. Instead::

    signals = StopSignals()
    try:
        ...build the nodes, add them to the executor...
        received = signals.spin(executor)
    finally:
        signals.start_cleanup(limit=12.0)
        ...stop the threads, then the executor, the nodes and last the context...

No rclpy here: the executor is anything with ``context.ok()`` and ``spin_once(timeout_sec)``.
"""

from __future__ import annotations

import faulthandler
import signal
import sys

#: The signals that stop a node: Ctrl-C and a supervisor's SIGINT, then its SIGTERM.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: [s] a node's clean-up limit (:meth:`StopSignals.start_cleanup`): below the 8 s a
#: supervisor waits after its SIGINT (``ff_tools.processes.ChildSpec.stop_timeout``), so a
#: stuck clean-up ends itself with every thread's stack before the SIGTERM and SIGKILL.
CLEANUP_LIMIT = 6.0
#: [s] longest wait of a node's spin loop (:meth:`StopSignals.spin`), i.e. how late it sees
#: a stop signal.
SIGNAL_POLL = 0.1

class _Startup:
    """A stop signal that came before :class:`StopSignals` existed (:func:`catch_stop_early`)."""

    received: str | None = None

    @classmethod
    def on_signal(cls, signum: int, _frame) -> None:
        cls.received = cls.received or signal.Signals(signum).name


def catch_stop_early() -> None:
    """Make SIGINT and SIGTERM only a flag from now on, until :class:`StopSignals` takes over.

    The first statement of a node process's entry point (``__main__.py``, or a module run as
    ``python -m``), before its heavy imports: rclpy, numpy, scipy or pinocchio take seconds to
    import, and a Ctrl-C meanwhile would otherwise be a KeyboardInterrupt traceback out of
    an import (exit -2; a SIGTERM: killed, -15). :class:`StopSignals` sees the signal
    (:meth:`StopSignals.stopped_early`), and main() then ends with 0 before building its node.
    Main thread only (``signal.signal``).
    """
    for sig in STOP_SIGNALS:
        signal.signal(sig, _Startup.on_signal)



class StopSignals:
    """SIGINT and SIGTERM set a flag (:attr:`received`); the handler never raises.

    An exception raised from a signal handler (KeyboardInterrupt, rclpy's shutdown) fires at
    any bytecode of the main thread, also inside rclpy's executor between a lock's acquire and
    its ``with`` block (CPython bpo-29988): the lock stays taken and a thread that waits on it
    then never ends (once in CI the bridge did not exit within 20 s of a SIGINT under load).
    So the handler only records the signal, and the main loop, polling, stops in order.

    Installing the handlers happens in the constructor: main thread only (Python runs
    signal handlers there and refuses ``signal.signal`` elsewhere).

    Attributes:
        received: name of the stop signal that arrived ("SIGINT", "SIGTERM"), or None.
    """

    def __init__(self) -> None:
        self.received: str | None = _Startup.received   # one during the imports counts too
        for sig in STOP_SIGNALS:
            signal.signal(sig, self._on_signal)

    def _on_signal(self, signum: int, _frame) -> None:
        self.received = signal.Signals(signum).name

    def stopped_early(self, name: str) -> bool:
        """True if a stop signal has come already, before the node ``name`` is built.

        main() then returns 0 at once: nothing is connected yet, so there is nothing to stop.
        Says so on stderr (the node's log).
        """
        if self.received is None:
            return False
        print(f"{name}: {self.received} during start-up: stopping before the node is built",
              file=sys.stderr, flush=True)
        return True

    def spin(self, executor, poll: float = SIGNAL_POLL) -> str | None:
        """Spin ``executor`` until a stop signal arrives or its context is shut down.

        Args:
            executor: an rclpy executor (``context.ok()``, ``spin_once(timeout_sec)``).
            poll: longest wait of one ``spin_once`` in [s], i.e. how late a signal is seen.

        Returns:
            The signal's name, or None when the context went down (or spin_once returned
            because of it) without one.
        """
        while executor.context.ok() and self.received is None:
            executor.spin_once(timeout_sec=poll)
        return self.received

    @staticmethod
    def start_cleanup(limit: float | None = None) -> None:
        """The process is stopping: further SIGINT/SIGTERM are ignored from now on.

        A second Ctrl-C, or the SIGTERM a supervisor sends after its SIGINT, does not cut the
        clean-up short (threads half stopped, the robot's last hold unsent).

        Args:
            limit: if given, a time limit on the rest of the process's life in [s]: once it
                has passed, every thread's stack goes to stderr and the process exits with
                code 1 (``faulthandler.dump_traceback_later``), so a stuck clean-up is named,
                never silent.
        """
        for sig in STOP_SIGNALS:
            signal.signal(sig, signal.SIG_IGN)
        if limit is not None:
            faulthandler.dump_traceback_later(limit, exit=True)

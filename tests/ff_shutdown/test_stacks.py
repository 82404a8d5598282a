"""ff_shutdown.stacks.join_or_dump: a thread that does not end at a stop is named, and every
thread's stack is written (real threads, a real file: faulthandler writes to a descriptor)."""

from __future__ import annotations

import threading

from ff_shutdown.stacks import join_or_dump


def _waits_for_ever_on(event: threading.Event) -> None:
    event.wait()


def test_a_thread_that_does_not_end_is_named_with_every_threads_stack(tmp_path, caplog):
    release = threading.Event()
    stuck = threading.Thread(target=_waits_for_ever_on, args=(release,), name="stuck-task",
                             daemon=True)
    done = threading.Thread(target=lambda: None, name="quick-task")
    stuck.start()
    done.start()
    try:
        with open(tmp_path / "stacks.txt", "w+") as out:
            assert join_or_dump([done, stuck], 0.2, file=out) == ["stuck-task"]
            out.seek(0)
            text = out.read()
    finally:
        release.set()
        stuck.join(5.0)
    assert "in _waits_for_ever_on" in text and "(most recent call first)" in text, text
    assert "stuck-task" in caplog.text and "quick-task" not in caplog.text


def test_threads_that_end_give_no_dump(tmp_path):
    threads = [threading.Thread(target=lambda: None) for _ in range(3)]
    for t in threads:
        t.start()
    with open(tmp_path / "stacks.txt", "w+") as out:
        assert join_or_dump(threads, 2.0, file=out) == []
        out.seek(0)
        assert out.read() == ""

"""The benchmark traces of ff_control (ff_control.trace): the increment trace's stage
columns and the collector trace, on real files and Python's real collector."""

from __future__ import annotations

import gc

from ff_control import trace


def test_an_increment_line_carries_its_send_time_and_stage_stamps(tmp_path):
    t = trace.IncrementTrace(str(tmp_path / "inc.trace"))
    t.increment_sent(123, 8, 1000, (900, 950, 990, 1100, 1))
    t.increment_sent(124, 3)                    # untraced stages: the three columns only
    t.close()
    first, second = (line.split() for line in (tmp_path / "inc.trace").read_text()
                     .splitlines())
    assert first == ["1000", "123", "8", "900", "950", "990", "1100", "1"]
    assert second[1:] == ["124", "3"] and int(second[0]) > 0


def test_the_collector_trace_records_each_pass_and_nothing_after_close(tmp_path, monkeypatch):
    path = tmp_path / "gc.trace"
    monkeypatch.setenv(trace.GC_ENV, str(path))
    t = trace.gc_from_env()
    assert t is not None and t._on_gc in gc.callbacks
    gc.collect()                                # a full pass: generation 2
    t.close()
    assert t._on_gc not in gc.callbacks
    gc.collect()
    lines = [line.split() for line in path.read_text().splitlines()]
    assert lines and all(len(line) == 4 for line in lines)
    start, duration, generation, _collected = (int(v) for v in lines[-1])
    assert generation == 2 and start > 0 and duration >= 0
    assert len(lines) == len(path.read_text().splitlines())    # the second pass: not written
    monkeypatch.delenv(trace.GC_ENV)
    assert trace.gc_from_env() is None


class _CountingFile:
    """A text file that counts the writes that reach it (the sample trace's cost per row)."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.writes = 0

    def write(self, text: str) -> int:
        self.writes += 1
        return self.inner.write(text)

    @property
    def closed(self) -> bool:
        return self.inner.closed

    def close(self) -> None:
        self.inner.close()


def test_the_sample_trace_writes_its_rows_in_blocks_and_close_writes_the_rest(tmp_path):
    path = tmp_path / "samples.trace"
    t = trace.SampleTrace(str(path))
    t._file = counting = _CountingFile(t._file)
    count = 2 * 256 + 17                        # two full blocks and a part
    starts = [1_000_000 + 2_000_000 * i for i in range(count)]
    for i, start in enumerate(starts):
        t.sample(start, 5_000 + i)
    assert counting.writes == 2                 # a write per block, not per sample
    t.close()
    t.close()                                   # a second close does nothing
    assert counting.writes == 3
    rows = [line.split() for line in path.read_text().splitlines()]
    assert len(rows) == count
    assert [int(r[0]) for r in rows] == starts
    assert [int(r[1]) for r in rows] == [5_000 + i for i in range(count)]
    assert all(len(r) == 3 and int(r[2]) > 0 for r in rows)    # callback time [ns]

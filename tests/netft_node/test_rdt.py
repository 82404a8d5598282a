"""RDT codec: requests, records, batch decoding, status words, sequence tracking."""

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from netft_node import rdt
from netft_node.errors import RdtProtocolError


def test_request_round_trip_and_bytes():
    req = rdt.RdtRequest(rdt.Command.START_REALTIME, 0)
    assert req.pack() == bytes.fromhex("1234000200000000")
    assert rdt.RdtRequest.unpack(req.pack()) == req
    bias = rdt.RdtRequest(rdt.Command.SET_SOFTWARE_BIAS, 7)
    assert bias.pack() == bytes.fromhex("1234004200000007")
    assert rdt.RdtRequest.unpack(bias.pack()) == bias


@pytest.mark.parametrize("data, why", [
    (b"", "8"),
    (bytes.fromhex("12340002000000"), "7 bytes"),
    (bytes.fromhex("123400020000000000"), "9 bytes"),
    (bytes.fromhex("4321000200000000"), "header 0x4321"),
    (bytes.fromhex("1234000500000000"), "unknown RDT command 0x0005"),
])
def test_request_corrupted(data, why):
    with pytest.raises(RdtProtocolError, match=why):
        rdt.RdtRequest.unpack(data)


def test_request_count_range():
    with pytest.raises(RdtProtocolError, match="sample count"):
        rdt.RdtRequest(rdt.Command.START_BUFFERED, -1)


@settings(deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1),
       st.lists(st.integers(-2**31, 2**31 - 1), min_size=6, max_size=6))
def test_record_round_trip(seq, ft, status, counts):
    rec = rdt.RdtRecord(seq, ft, status, tuple(counts))
    data = rec.pack()
    assert len(data) == rdt.RECORD_SIZE
    assert data == struct.pack(">III6i", seq, ft, status, *counts)
    assert rdt.RdtRecord.unpack(data) == rec
    arr = rdt.decode_records(data)
    assert int(arr["rdt_sequence"][0]) == seq and int(arr["status"][0]) == status
    assert arr["counts"][0].tolist() == counts


def test_record_corrupted_and_out_of_range():
    good = rdt.RdtRecord(1, 2, 0, (1, -2, 3, -4, 5, -6)).pack()
    for bad in (good[:-1], good + b"\0", b""):
        with pytest.raises(RdtProtocolError, match="bytes"):
            rdt.RdtRecord.unpack(bad)
    with pytest.raises(RdtProtocolError, match="count"):
        rdt.RdtRecord(1, 2, 0, (2**31, 0, 0, 0, 0, 0))
    with pytest.raises(RdtProtocolError, match="6"):
        rdt.RdtRecord(1, 2, 0, (0, 0, 0))


def test_buffered_datagram_batch_decode_matches_struct():
    rng = np.random.default_rng(3)
    counts = rng.integers(-2**31, 2**31 - 1, size=(40, 6))
    seq = np.arange(100, 140)
    data = rdt.encode_records(seq, seq * 7, np.zeros(40, np.uint32), counts)
    assert rdt.check_datagram_size(len(data)) == 40
    arr = rdt.decode_records(data)
    for i in (0, 17, 39):
        rec = rdt.RdtRecord.unpack(data[i * 36:(i + 1) * 36])
        assert rec.rdt_sequence == 100 + i and rec.ft_sequence == 7 * (100 + i)
        assert list(rec.counts) == counts[i].tolist() == arr["counts"][i].tolist()


def test_decode_batch_is_the_struct_decode_in_si():
    # The hot path's one-pass decode against RdtRecord.unpack (struct) record by record.
    rng = np.random.default_rng(5)
    scale = np.array([1e-6, 2e-6, 3e-6, 1e-7, 2e-7, 3e-7])
    for n in (0, 1, 2, 14, 40, 333):
        counts = rng.integers(-2**31, 2**31 - 1, size=(n, 6))
        seq = rng.integers(0, 2**32, size=n, dtype=np.uint64)
        status = rng.integers(0, 2**32, size=n, dtype=np.uint64)
        data = bytearray(rdt.encode_records(seq, seq, status, counts) + b"\xff" * 35)
        wrench, st_words, sequence = rdt.decode_batch(data, n, scale)
        assert wrench.shape == (n, 6) and wrench.dtype == np.float64
        for i in range(n):
            rec = rdt.RdtRecord.unpack(bytes(data[i * 36:(i + 1) * 36]))
            assert int(sequence[i]) == rec.rdt_sequence and int(st_words[i]) == rec.status
            assert wrench[i].tolist() == (np.array(rec.counts) * scale).tolist()
        # New arrays: the receiver reuses its buffer for the next drain.
        data[:] = b"\0" * len(data)
        if n:
            assert int(sequence[-1]) == int(seq[-1]) and wrench[-1].tolist() != [0.0] * 6


def test_decode_batch_refuses_truncated_input_and_bad_scale():
    data = rdt.encode_records(np.arange(1, 4), np.arange(1, 4), np.zeros(3), np.ones((3, 6)))
    for buf, count in ((data[:-1], 3), (data[:35], 1), (b"", 1), (data, 4), (data, -1)):
        with pytest.raises(RdtProtocolError, match="records asked"):
            rdt.decode_batch(buf, count, np.ones(6))
    # A corrupted tail (a partial record after whole ones) is not read.
    wrench, _, seq = rdt.decode_batch(data + b"\x01" * 20, 3, np.ones(6))
    assert seq.tolist() == [1, 2, 3] and wrench.tolist() == [[1.0] * 6] * 3
    with pytest.raises(RdtProtocolError, match="scale"):
        rdt.decode_batch(data, 3, np.ones(3))


def test_record_ints_are_decode_batchs_values_as_ints():
    # One struct call per drain (up to 64 records), numpy for a backlog: the same numbers.
    rng = np.random.default_rng(6)
    for n in (0, 1, 2, 14, 64, 65, 333):
        counts = rng.integers(-2**31, 2**31 - 1, size=(n, 6))
        seq = rng.integers(0, 2**32, size=n, dtype=np.uint64)
        status = rng.integers(0, 2**32, size=n, dtype=np.uint64)
        data = bytearray(rdt.encode_records(seq, seq + 1, status, counts) + b"\xff" * 35)
        _, st_words, sequence = rdt.decode_batch(data, n, np.ones(6))
        ints = rdt.record_ints(data, n)
        assert type(ints) is tuple and len(ints) == n * rdt.RECORD_INTS
        assert ints[0::8] == tuple(sequence.tolist()) and ints[1::8] == tuple(st_words.tolist())
        for j in range(6):
            assert ints[2 + j::8] == tuple(counts[:, j].tolist())
    data = rdt.encode_records(np.arange(1, 4), np.arange(1, 4), np.zeros(3), np.ones((3, 6)))
    for buf, count in ((data[:-1], 3), (b"", 1), (data, -1)):
        with pytest.raises(RdtProtocolError, match="records asked"):
            rdt.record_ints(buf, count)


def test_a_consecutive_batch_continues_the_stream_anything_else_goes_to_update():
    t = rdt.SequenceTracker()
    assert not t.continues((1, 2, 3))              # no baseline yet
    t.update(np.array([1, 2, 3]))
    assert t.continues((4,)) and t.continues((5, 6)) and t.continues((7, 8, 9))
    for batch in ((11,), (10, 12), (10, 11, 11), (10, 12, 11), (9, 10), ()):
        assert not t.continues(batch), batch
    assert (t.received, t.lost, t.highest) == (9, 0, 9)
    t.restart()
    assert not t.continues((10,))                  # after a restart: the general path
    t = rdt.SequenceTracker()
    t.update(np.array([2**32 - 3, 2**32 - 2]))     # joined just before the 32-bit wrap
    assert not t.continues((2**32 - 1, 0, 1))      # across it: the general path
    t.update(np.array([2**32 - 1, 0, 1]))
    assert t.continues((2, 3)) and (t.received, t.lost, t.duplicated) == (7, 0, 0)
    t.restart()
    assert not t.continues((4,))                   # after a restart: the general path


@pytest.mark.parametrize("size, why", [(0, "short"), (35, "short"), (37, "whole number"),
                                       (1441, "oversized"), (36 * 41, "oversized")])
def test_datagram_sizes_rejected(size, why):
    with pytest.raises(RdtProtocolError, match=why):
        rdt.check_datagram_size(size)
    if size % 36:
        with pytest.raises(RdtProtocolError):
            rdt.decode_records(b"\0" * size)


def test_status_decoding():
    assert rdt.status_severity(0) is rdt.Severity.OK
    assert rdt.status_severity(0x80010000) is rdt.Severity.WARNING
    assert rdt.status_severity(0x00010000) is rdt.Severity.WARNING
    assert rdt.status_severity(0x80020000) is rdt.Severity.ERROR
    assert rdt.status_severity(0x00000001) is rdt.Severity.ERROR
    assert rdt.decode_status(0x80020000) == ("error_summary", "saturation")
    assert rdt.decode_status(0x00000004) == ("bit_2",)
    assert "saturation" in rdt.describe_status(0x80020000)
    assert rdt.describe_status(0) == "0x00000000"


def track(*batches, window=4096):
    t = rdt.SequenceTracker(window)
    for b in batches:
        t.update(np.array(b, dtype=np.uint32))
    return t


def test_tracker_in_order_and_loss():
    t = track(range(1, 1001))
    assert (t.received, t.lost, t.reordered, t.duplicated) == (1000, 0, 0, 0)
    t = track([1, 2, 3], [6, 7], [10])
    assert (t.lost, t.reordered, t.duplicated) == (4, 0, 0)


def test_tracker_reorder_and_duplicates():
    t = track([1, 3, 2, 4], [4, 6], [5, 5])
    assert (t.lost, t.reordered, t.duplicated) == (0, 2, 2)


def test_tracker_wraps_around_32_bits():
    t = track([2**32 - 2, 2**32 - 1], [0, 1, 3])
    assert (t.received, t.lost, t.reordered, t.duplicated) == (5, 1, 0, 0)


def test_tracker_resync_and_restart():
    t = track([100000, 100001], [1, 2, 3], window=100)
    assert (t.lost, t.duplicated, t.resyncs) == (0, 0, 1)
    t.restart()
    t.update(np.arange(1, 51, dtype=np.uint32))
    assert (t.lost, t.duplicated) == (0, 0)
    assert t.highest == 50
    t.restart()  # a new stream whose first records went missing
    t.update(np.array([4, 5], dtype=np.uint32))
    assert t.lost == 3


@settings(deadline=None)
@given(st.permutations(list(range(1, 40))))
def test_tracker_any_permutation_is_all_reordered_or_in_order(perm):
    t = rdt.SequenceTracker()
    t.update(np.array(perm, dtype=np.uint32))
    assert t.lost == 0 and t.duplicated == 0 and t.received == 39


def test_tracker_old_stream_records_after_a_restart_are_not_loss():
    t = track(range(1, 101))
    t.restart()  # re-requested while the old stream was only late
    t.update(np.array([101, 102, 103], dtype=np.uint32))  # old stream, still in flight
    t.update(np.array([1, 2, 3, 4], dtype=np.uint32))  # the new stream
    t.update(np.array([5, 7], dtype=np.uint32))
    assert (t.received, t.lost, t.reordered, t.duplicated) == (109, 1, 0, 0)


def test_tracker_numbering_that_continues_across_requests():
    t = track(range(1, 11), window=16)
    t.restart()
    t.update(np.arange(11, 40, dtype=np.uint32))  # the sensor did not restart numbering
    t.update(np.array([41], dtype=np.uint32))
    assert (t.received, t.lost, t.duplicated) == (40, 1, 0)


def test_tracker_two_quick_restarts_do_not_fake_duplicates():
    t = track(range(1, 2001))
    t.restart()
    t.restart()  # re-requested twice before the new stream arrived
    t.update(np.arange(1, 301, dtype=np.uint32))  # the first new stream
    t.update(np.arange(1, 501, dtype=np.uint32))  # the second request restarted it again
    assert (t.lost, t.duplicated, t.reordered) == (0, 0, 0)
    assert t.received == 2800


def test_sequence_tracker_fast_path_counts_as_the_general_path():
    """Contiguous batches take a shortcut; every count must match the general path's."""

    class General(rdt.SequenceTracker):
        def update(self, sequences):
            self._update_general(np.asarray(sequences, dtype=np.int64))

    rng = np.random.default_rng(7)
    fast, general = rdt.SequenceTracker(64, 16), General(64, 16)
    seq = 2 ** 32 - 300                       # wraps mid-way
    for step in range(600):
        n = int(rng.integers(1, 9))
        batch = [(seq + i) % 2 ** 32 for i in range(n)]
        seq += n
        kind = rng.random()
        if kind < 0.05:
            seq += int(rng.integers(1, 5))    # a gap: records lost
        elif kind < 0.08 and len(batch) > 2:
            batch[0], batch[1] = batch[1], batch[0]   # reordered
        elif kind < 0.10:
            batch.append(batch[-1])           # duplicated
        elif kind < 0.11:
            fast.restart(), general.restart()     # a new stream request
            seq = 1
            continue
        fast.update(np.array(batch, dtype=np.uint32))
        general.update(np.array(batch, dtype=np.uint32))
        got = (fast.received, fast.lost, fast.reordered, fast.duplicated, fast.highest)
        want = (general.received, general.lost, general.reordered, general.duplicated,
                general.highest)
        assert got == want, (step, batch)
    assert fast.lost > 0 and fast.reordered > 0 and fast.duplicated > 0

"""The D71 client's command handles and the rule that completes or fails a motion command
on a joint state (kawasaki_bridge.commands), without a link."""

from __future__ import annotations

import pytest

from kawasaki_bridge import protocol as p
from kawasaki_bridge.commands import (
    ERROR_STATES,
    CommandHandle,
    motion_progress,
    raise_if_failed,
)
from kawasaki_bridge.errors import CommandError, ConnectionLostError


def replied(packet: p.Packet, code: int = p.Reply.OK) -> CommandHandle:
    handle = CommandHandle(packet)
    handle.reply_code = code
    return handle


def state(completed: int, status: int = 0) -> p.JointState:
    return p.JointState(id=completed, status=status)


def test_a_motion_command_completes_when_the_completed_id_reaches_it():
    first, second = replied(p.MoveJointsRelative(id=7)), replied(p.MoveJointsRelative(id=8))
    assert motion_progress([first, second], state(6), base_completed=5) == ([], [])
    assert motion_progress([first, second], state(7), base_completed=5) == ([first], [])
    assert motion_progress([first, second], state(9), base_completed=5) == (
        [first, second], [])


def test_the_completed_id_the_connection_started_with_completes_nothing():
    handle = replied(p.MoveJoints(id=7))
    assert motion_progress([handle], state(7), base_completed=7) == ([], [])
    assert motion_progress([handle], state(8), base_completed=7) == ([handle], [])


def test_completion_wraps_past_the_last_id():
    handle = replied(p.MovePose(id=p.ID_MAX))
    assert motion_progress([handle], state(p.ID_MAX - 1), base_completed=None) == ([], [])
    assert motion_progress([handle], state(2), base_completed=None) == ([handle], [])


def test_commands_not_replied_ok_and_commands_without_motion_are_left_alone():
    unanswered = CommandHandle(p.MoveJointsRelative(id=3))
    refused = replied(p.MoveJointsRelative(id=4), p.Reply.OUT_OF_LIMITS)
    hold = replied(p.Hold(id=5))
    latched = state(9, p.Status.ERROR_LATCHED)
    for _ in range(ERROR_STATES + 1):
        assert motion_progress([unanswered, refused, hold], latched, 1) == ([], [])
    assert (unanswered.error_states, refused.error_states, hold.error_states) == (0, 0, 0)


def test_error_states_in_a_row_fail_a_running_motion_and_a_clear_state_resets_them():
    handle = replied(p.MoveJointsRelative(id=20))
    latched, clear = state(10, p.Status.ERROR_LATCHED), state(10)
    for _ in range(ERROR_STATES - 1):
        assert motion_progress([handle], latched, 10) == ([], [])
    assert motion_progress([handle], clear, 10) == ([], [])
    assert handle.error_states == 0
    for _ in range(ERROR_STATES - 1):
        assert motion_progress([handle], latched, 10) == ([], [])
    assert handle.reply_code == p.Reply.OK
    assert motion_progress([handle], latched, 10) == ([], [handle])
    assert handle.reply_code == p.Reply.MOTION_ERROR


def test_a_handle_finishes_once_and_calls_back_on_any_thread_once_done():
    handle = CommandHandle(p.MoveJoints(id=1))
    seen = []
    handle.add_done_callback(seen.append)
    assert not handle.done and not handle.wait(0.0)
    handle._finish()
    handle._finish("too late")
    assert handle.ok and handle.error is None and seen == [handle]
    handle.add_done_callback(seen.append)     # already done: called at once
    assert seen == [handle, handle]


def test_raise_if_failed_tells_a_refusal_from_a_lost_link():
    ok = CommandHandle(p.MoveJoints(id=1))
    ok._finish()
    raise_if_failed(ok)
    refused = replied(p.MoveJoints(id=2), p.Reply.OUT_OF_LIMITS)
    refused._finish("controller replied 2 (OUT_OF_LIMITS) to command 2")
    with pytest.raises(CommandError, match="OUT_OF_LIMITS") as err:
        raise_if_failed(refused)
    assert err.value.reply_code == p.Reply.OUT_OF_LIMITS
    lost = CommandHandle(p.MoveJoints(id=3))
    lost._finish("controller lost: no state for 0.600 s")
    with pytest.raises(ConnectionLostError, match="no state"):
        raise_if_failed(lost)

"""The bridge's hold path: a hold reaches the D71 wire while a move's target check runs.

The simulated D71 is a real process (its wire log is the witness); the bridge node runs in
this process, in an rclpy context and a 4-thread executor of its own, so that its target
check (``kawasaki_bridge.limits.checked_move``, the IK of a Move goal) can be made to block
until the test lets it go: the window in which, before issue 16's send lock, a hold waited
for the check (the move was sent first and the hold came 5-33 ms late). The test's probe
talks to the bridge over real DDS from another context:

- a hold called while a move's check runs is on the wire before the check ends, and the
  move is then never sent (its goal ends "held"); the next move is sent and completes;
- the goal is answered only once its check and send are done (they run in the goal
  callback), so no cancel comes during a check; a cancel right after the answer holds it;
- two goals checked at once: the second one, whose check began before the first was sent,
  is checked again behind it (the queue's target), never against the stale pose;
- the hold is served with no executor spinning (its own wait set and thread), and a hold
  whose D71 reply has not come yet keeps no later hold from the wire;
- a cancelled move is held as soon as its cancel is accepted, before rclpy marks the goal
  CANCELING (the bridge's own flag);
- a goal whose goal callback did not run on its accepted callback's thread is refused (its
  move is never sent with a baseline taken after the response) and the robot held; a goal
  callback failing after its send holds the robot and raises.

The first runs as the bridge's main() runs the nodes (the Move server's requests taken one
at a time on a thread of its own, where a cancel is taken after the check it arrived in:
the move is sent and held at once); the last two with the Move server's callbacks
overlapping on a multi-threaded executor, the case the node's send lock guards.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from bridge_probe import Probe
from fault_kit import motions_rx, wire_packets
from std_srvs.srv import Trigger

from ff_interfaces.action import Move
from support import CellPorts, bridge_argv, sim_cell_argv

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

G = Move.Goal
HOLD_COM = 9
BLOCK_LIMIT = 20.0  # [s] a blocked check gives up by itself (a failing test never hangs)


class GatedCheck:
    """``limits.checked_move`` that blocks, once per gate, until the test opens it."""

    def __init__(self, real) -> None:
        self.real = real
        self.entered = threading.Event()
        self.gate = threading.Event()
        self.gate.set()
        self.calls: list[list[float] | None] = []   # the joints each check started from
        self.done = 0

    def close(self) -> None:
        """Block the next check at the gate."""
        self.entered.clear()
        self.gate.clear()

    def __call__(self, kind, target, joints, pose, reach):
        self.calls.append(None if joints is None else list(joints))
        self.entered.set()
        self.gate.wait(BLOCK_LIMIT)
        try:
            return self.real(kind, target, joints, pose, reach)
        finally:
            self.done += 1


@pytest.fixture(params=["main"])
def bridge(request, processes, rclpy_context, tmp_path: Path, monkeypatch):
    """sim_cell as a process, the bridge in this process (own context), a probe.

    ``main`` (the default): as the bridge's main() runs it, the node on a 4-thread executor
    and its Move server's requests on a thread of their own (``start_loop``).
    ``overlapping`` (parametrize indirectly): the Move server left on the node's 4-thread
    executor (reentrant callbacks), so that two goals' checks and a cancel overlap.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import MultiThreadedExecutor

    from kawasaki_bridge import limits
    from kawasaki_bridge.node import BridgeNode

    gated = GatedCheck(limits.checked_move)
    monkeypatch.setattr(limits, "checked_move", gated)
    ports = CellPorts()
    wire_log = tmp_path / "wire.log"
    sim = processes(sim_cell_argv(ports, {"wire_log": str(wire_log)}), name="sim")
    assert sim.wait_for_output("sim_cell ready", 90), sim.output()
    argv = bridge_argv(ports, {"speed_percent": 10})
    ctx = Context()
    rclpy.init(args=argv[argv.index("--ros-args"):], context=ctx)
    node = BridgeNode(apart=request.param == "main", context=ctx)
    executor = MultiThreadedExecutor(num_threads=4, context=ctx)
    executor.add_node(node)
    node.start_loop()
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    probe = Probe(rclpy_context)
    try:
        assert probe.move.wait_for_server(timeout_sec=60.0)
        assert probe.hold.wait_for_service(timeout_sec=60.0)
        assert probe.spin_until(lambda: probe.connected() and probe.joints is not None, 60.0)
        yield {"probe": probe, "check": gated, "wire_log": wire_log, "node": node,
               "executor": executor}
    finally:
        gated.gate.set()
        probe.close()
        node.stop_io()
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        ctx.try_shutdown()
        spinner.join(5.0)


def holds_rx(path: Path, since: float) -> list:
    return [pk for pk in wire_packets(path)
            if pk.direction == "RX" and pk.com == HOLD_COM and pk.t > since]


class Goal:
    """A Move goal sent; its result is asked for as soon as it is accepted (as every client
    of the bridge does: it keeps a result only RESULT_TIMEOUT after the goal's end)."""

    def __init__(self, probe: Probe, kind: int, target) -> None:
        self.probe = probe
        self.sent = probe.move.send_goal_async(G(kind=kind, target=[float(v) for v in target],
                                                 timeout=30.0))
        self.sent.add_done_callback(self._accepted)
        self.result_future = None

    def _accepted(self, future) -> None:
        self.handle = future.result()
        assert self.handle.accepted
        self.result_future = self.handle.get_result_async()

    def accepted(self):
        # (the done callback runs as an executor task: spin until it has)
        assert self.probe.spin_until(lambda: self.result_future is not None, 20.0)
        return self.handle

    def response(self):
        self.accepted()
        return self.probe.wait_future(self.result_future, 30.0)


def start_goal(probe: Probe, kind: int, target) -> Goal:
    return Goal(probe, kind, target)


def result_of(probe: Probe, goal: Goal) -> Move.Result:
    return goal.response().result


STEP = [0.0, 0.0, -0.005, 0.0, 0.0, 0.0]            # 5 mm down, kind 8


def test_a_hold_reaches_the_wire_while_a_move_is_checked_and_that_move_is_never_sent(bridge):
    probe, check, wire = bridge["probe"], bridge["check"], bridge["wire_log"]
    t0 = time.monotonic()
    check.close()
    goal = start_goal(probe, G.KIND_FLANGE_RELATIVE, STEP)
    assert probe.spin_until(check.entered.is_set, 20.0)
    hold = probe.hold.call_async(Trigger.Request())
    # The check still blocks: the hold is on the wire all the same.
    on_wire = probe.spin_until(lambda: holds_rx(wire, t0), 10.0)
    still_checking = check.done == 0
    check.gate.set()
    assert on_wire and still_checking, "the hold waited for the move's target check"
    assert probe.wait_future(hold, 10.0).success
    res = result_of(probe, goal)
    assert not res.success and "held (Com 9) during its target check" in res.message, \
        res.message
    probe.spin_until(lambda: False, 0.3)
    assert motions_rx(wire, t0) == [], "a move checked across a hold was sent after it"
    # Nothing is stuck: the next move goes out after the hold and completes.
    res = result_of(probe, start_goal(probe, G.KIND_FLANGE_RELATIVE, STEP))
    assert res.success, res.message
    moves = motions_rx(wire, t0)
    assert len(moves) == 1 and moves[0].t > holds_rx(wire, t0)[0].t


@pytest.mark.parametrize("bridge", ["main", "overlapping"], indirect=True)
def test_a_goal_is_answered_once_its_move_is_sent_and_a_cancel_then_holds_it(bridge):
    # The goal callback checks and sends the move, so the goal response (the client's
    # handle, needed to cancel) comes only after the send: no cancel can come during the
    # check. A cancel right after the response holds the move at once; the goal ends
    # cancelled, and nothing goes out after it.
    probe, check, wire = bridge["probe"], bridge["check"], bridge["wire_log"]
    t0 = time.monotonic()
    check.close()
    goal = start_goal(probe, G.KIND_FLANGE_RELATIVE, STEP)
    assert probe.spin_until(check.entered.is_set, 20.0)
    assert not probe.spin_until(goal.sent.done, 0.5), "the goal was answered during its check"
    check.gate.set()
    cancel = goal.accepted().cancel_goal_async()
    probe.wait_future(cancel, 10.0)
    res = goal.response()
    probe.spin_until(lambda: False, 0.3)
    moves, holds = motions_rx(wire, t0), holds_rx(wire, t0)
    assert len(moves) == 1 and holds and holds[0].t > moves[0].t, (moves, holds)
    assert res.status == 5 and "cancelled (hold sent)" in res.result.message, \
        (res.status, res.result.message)                 # GoalStatus.STATUS_CANCELED


@pytest.mark.parametrize("bridge", ["overlapping"], indirect=True)
def test_a_move_sent_during_another_check_makes_that_one_check_again_behind_it(bridge):
    probe, check, wire = bridge["probe"], bridge["check"], bridge["wire_log"]
    t0 = time.monotonic()
    here = list(probe.joints)
    check.close()
    first = start_goal(probe, G.KIND_FLANGE_RELATIVE, STEP)
    assert probe.spin_until(check.entered.is_set, 20.0)
    # A second goal's check starts from the same pose while the first one's blocks ...
    second = start_goal(probe, G.KIND_FLANGE_RELATIVE, STEP)
    assert probe.spin_until(lambda: len(check.calls) >= 2, 20.0), \
        "a second goal's check waited for the first one's"
    check.gate.set()
    a, b = result_of(probe, first), result_of(probe, second)
    assert a.success and b.success, (a.message, b.message)
    # ... whichever was sent second was checked again, behind the first one's target.
    starts = [np.asarray(c) for c in check.calls]
    assert len(starts) >= 3, "no check was repeated after the other move went out"
    assert sum(np.allclose(s, here, atol=1e-6) for s in starts) == 2
    assert not np.allclose(starts[-1], here, atol=1e-6)
    assert len(motions_rx(wire, t0)) == 2


def test_a_hold_after_the_goal_response_stops_that_move_and_nothing_follows_it(bridge):
    # rclpy sends the goal response before handle_accepted; a client that holds from the
    # response on (ff_control's release hold) must stop that move. The bridge sends it from
    # the goal callback, before the response: the hold reaches the wire after it (the
    # controller drops it), nothing motion goes out after the hold, and the goal ends held.
    probe, wire, node = bridge["probe"], bridge["wire_log"], bridge["node"]
    server = node._move_server
    real = server._handle_accepted_callback
    gate = threading.Event()

    def gated(goal_handle):
        gate.wait(BLOCK_LIMIT)
        real(goal_handle)

    server._handle_accepted_callback = gated
    try:
        t0 = time.monotonic()
        goal = start_goal(probe, G.KIND_FLANGE_RELATIVE, STEP)
        goal.accepted()                       # the response is out, the execution not begun
        hold = probe.hold.call_async(Trigger.Request())
        assert probe.wait_future(hold, 10.0).success
        assert probe.spin_until(lambda: holds_rx(wire, t0), 10.0)
        gate.set()
        res = result_of(probe, goal)
    finally:
        gate.set()
        server._handle_accepted_callback = real
    probe.spin_until(lambda: False, 0.3)
    held_at = holds_rx(wire, t0)[0].t
    moves = motions_rx(wire, t0)
    assert len(moves) == 1 and moves[0].t < held_at, \
        f"moves at {[m.t for m in moves]}, the hold at {held_at}"
    assert not res.success and "held (Com 9)" in res.message, res.message


def test_a_move_whose_goal_is_never_accepted_is_held(bridge, monkeypatch):
    # The goal callback sent the move; rclpy then failed to accept the goal (here: its goal
    # handle could not be made, so the client is told "rejected"): no goal follows that
    # move, so the bridge holds it at once.
    import rclpy.action.server as rclpy_server

    probe, wire = bridge["probe"], bridge["wire_log"]

    def no_handle(*_args, **_kwargs):
        raise RuntimeError("test: no goal handle")

    t0 = time.monotonic()
    monkeypatch.setattr(rclpy_server, "ServerGoalHandle", no_handle)
    response = probe.wait_future(probe.move.send_goal_async(
        G(kind=G.KIND_FLANGE_RELATIVE, target=STEP, timeout=30.0)), 10.0)
    assert not response.accepted
    assert probe.spin_until(lambda: holds_rx(wire, t0), 10.0), \
        "a move whose goal was never accepted was not held"
    moves, held_at = motions_rx(wire, t0), holds_rx(wire, t0)[0].t
    assert len(moves) == 1 and moves[0].t < held_at


def test_the_hold_is_served_off_the_executor_and_a_reply_not_yet_in_keeps_no_hold_waiting(
        bridge, monkeypatch):
    # The node's executor stops: /kawasaki/hold is still served (bridge-hold's wait set).
    # The first hold's D71 reply is held back in the bridge: its answer waits for it (on a
    # hold-reply thread), and a second hold goes to the wire and is answered meanwhile.
    from kawasaki_bridge import node as bridge_node

    probe, wire, node = bridge["probe"], bridge["wire_log"], bridge["node"]
    assert bridge["executor"].shutdown(timeout_sec=10.0)
    monkeypatch.setattr(bridge_node, "SERVICE_REPLY_TIMEOUT", BLOCK_LIMIT)
    client = node.client
    real_reply, deferred = client._on_reply, []

    def defer_the_first_hold_reply(reply) -> None:
        handle = client._pending.get(reply.id)
        if not deferred and handle is not None and handle.packet.COM == HOLD_COM:
            deferred.append(reply)
            return
        real_reply(reply)

    monkeypatch.setattr(client, "_on_reply", defer_the_first_hold_reply)
    t0 = time.monotonic()
    first = probe.hold.call_async(Trigger.Request())
    assert probe.spin_until(lambda: deferred and holds_rx(wire, t0), 10.0), \
        "no hold on the wire with the node's executor stopped"
    second = probe.hold.call_async(Trigger.Request())
    answered = probe.spin_until(second.done, 10.0)
    first_pending = not first.done()
    real_reply(deferred[0])                  # the first hold's reply, late
    assert answered and first_pending, "the second hold waited for the first one's reply"
    assert second.result().success, second.result().message
    assert probe.wait_future(first, 10.0).success
    assert len(holds_rx(wire, t0)) == 2


def test_a_cancelled_move_is_held_before_rclpy_marks_its_goal_canceling(bridge):
    # rclpy marks a goal CANCELING only once the cancel callback has returned; here that
    # callback is kept from returning: the goal's thread, woken by it, holds all the same.
    probe, wire, node = bridge["probe"], bridge["wire_log"], bridge["node"]
    server = node._move_server
    real = server._cancel_callback
    gate, entered = threading.Event(), threading.Event()

    def gated(goal_handle):
        response = real(goal_handle)
        entered.set()
        gate.wait(BLOCK_LIMIT)
        return response

    server._cancel_callback = gated
    try:
        t0 = time.monotonic()
        far = np.radians([150.0, 20.0, -70.0, 0.0, -90.0, 0.0])      # seconds at 10 %
        goal = start_goal(probe, G.KIND_JOINTS_ABSOLUTE, far)
        handle = goal.accepted()
        assert probe.spin_until(lambda: motions_rx(wire, t0), 10.0)
        cancel = handle.cancel_goal_async()
        assert probe.spin_until(entered.is_set, 10.0)
        held = probe.spin_until(lambda: holds_rx(wire, t0), 10.0)
        gate.set()
        assert held, "the cancelled move waited for rclpy's CANCELING state to be held"
        probe.wait_future(cancel, 10.0)
        res = goal.response()
    finally:
        gate.set()
        server._cancel_callback = real
    assert not res.result.success and "cancelled (hold sent)" in res.result.message, \
        (res.status, res.result.message)


class _Accepted:
    """What rclpy hands the accepted callback: the goal's handle, its request the very
    object the goal callback saw."""

    def __init__(self, request) -> None:
        self.request = request
        self.goal_id = type("GoalId", (), {"uuid": list(os.urandom(16))})()
        self.is_cancel_requested = False
        self.executed = False

    def execute(self) -> None:
        self.executed = True


def test_a_goals_hold_baseline_is_its_own_even_when_request_ids_are_reused(
        bridge, monkeypatch):
    # REVIEW L7. The hold count at a goal's callback (the L5 baseline) used to be kept under
    # id(request); an id is reused once its object is collected, e.g. a request whose goal
    # response failed (its accepted callback never runs). Every object here has the same
    # id(), as reuse would give: two requests taken on two threads (the node's reentrant
    # executor), a hold, then each one's acceptance. Both came before the hold, so no move
    # may go out after it; keyed by id() the second found no baseline and was sent.
    from concurrent.futures import ThreadPoolExecutor

    from kawasaki_bridge import node as bridge_node

    node, wire = bridge["node"], bridge["wire_log"]
    monkeypatch.setattr(bridge_node, "id", lambda _obj: 7, raising=False)
    requests = [G(kind=G.KIND_FLANGE_RELATIVE, target=STEP, timeout=30.0) for _ in range(2)]
    handles = [_Accepted(r) for r in requests]
    t0 = time.monotonic()
    pools = [ThreadPoolExecutor(1), ThreadPoolExecutor(1)]
    try:
        for pool, request in zip(pools, requests, strict=True):
            assert pool.submit(node._on_goal, request).result(10.0) is not None
        assert node._hold("test: after both goal callbacks") is not None
        for pool, handle in zip(pools, handles, strict=True):
            pool.submit(node._on_accepted, handle).result(30.0)
    finally:
        for pool in pools:
            pool.shutdown()
    sent = [node._sent.pop(bytes(h.goal_id.uuid)) for h in handles]
    assert all(h.executed for h in handles)
    probe = bridge["probe"]
    probe.spin_until(lambda: False, 0.3)
    held_at = holds_rx(wire, t0)[0].t
    late = [m.t for m in motions_rx(wire, t0) if m.t > held_at]
    assert late == [], (f"a move went out after a hold that followed its goal callback "
                        f"({[s.message for s in sent]})")


def test_a_goal_whose_callback_ran_on_another_thread_is_refused_and_the_robot_held(bridge):
    # review L1. rclpy runs a request's goal callback and its accepted callback in one step
    # on one thread. Were they ever apart (here the goal callback is made to run on a thread
    # of its own), the accepted callback finds no check of its goal: sending the move then
    # (as main did) takes its hold baseline after the goal response, so a hold the client
    # sends from the response on could not keep it off the wire. The goal is refused
    # instead, and the robot held: the move the goal callback sent elsewhere has no goal.
    from concurrent.futures import ThreadPoolExecutor

    from kawasaki_bridge.node import NOT_ITS_THREAD

    probe, wire, node = bridge["probe"], bridge["wire_log"], bridge["node"]
    server = node._move_server
    real = server._goal_callback
    pool = ThreadPoolExecutor(1)
    server._goal_callback = lambda request: pool.submit(real, request).result(BLOCK_LIMIT)
    try:
        t0 = time.monotonic()
        res = result_of(probe, start_goal(probe, G.KIND_FLANGE_RELATIVE, STEP))
    finally:
        server._goal_callback = real
        pool.shutdown()
    probe.spin_until(lambda: False, 0.3)
    moves, holds = motions_rx(wire, t0), holds_rx(wire, t0)
    assert not res.success and f"{NOT_ITS_THREAD}: not sent" in res.message, res.message
    assert len(moves) == 1, f"{len(moves)} moves: the accepted callback sent one more"
    assert holds and holds[0].t > moves[0].t, (moves, holds)


class InjectedFault(Exception):
    pass


class _FailingTrace:
    """The bridge's latency trace, raising once the goal callback's move is sent."""

    def goal_request(self, request) -> None:
        pass

    def request_seen(self, request) -> int:
        return 0

    def goal_sent(self, *_stamps) -> None:
        raise InjectedFault("test: the goal callback fails after its send")


def test_a_goal_callback_failing_after_its_send_holds_the_robot_and_raises(bridge,
                                                                            monkeypatch):
    # review L2. The move is on the wire; the goal callback then raises (here its trace
    # hook): no goal response, no goal will follow that move. The robot is held, and the
    # error still propagates (main(): the bridge's loop thread fails, the bridge stops).
    probe, wire, node = bridge["probe"], bridge["wire_log"], bridge["node"]
    monkeypatch.setattr(node, "_trace", _FailingTrace())
    t0 = time.monotonic()
    with pytest.raises(InjectedFault):
        node._on_goal(G(kind=G.KIND_FLANGE_RELATIVE, target=STEP, timeout=30.0))
    assert probe.spin_until(lambda: holds_rx(wire, t0), 10.0), \
        "a move whose goal callback failed after the send was not held"
    moves, holds = motions_rx(wire, t0), holds_rx(wire, t0)
    assert len(moves) == 1 and holds[0].t > moves[0].t, (moves, holds)

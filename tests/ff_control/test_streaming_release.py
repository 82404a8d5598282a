"""The release watch's view of the increments in flight, kept per flight change
(ff_control.streaming._release_view): the same hold decisions at the same samples as the
watch that computed it on every sample (main 33eb80b, the reference here)."""

from __future__ import annotations

import time

import numpy as np
import pytest
from runner_fakes import FakeHandle, make

from ff_control.goal_runner import Goal, _Run
from ff_control.loop import MODE_POSITION, Increment, Observation
from ff_control.mover import MoveResult
from ff_control.streaming import _RELEASE_LOCK, StreamingMoves, _pending, _release_view


def reference_release(self, run, let_go) -> None:
    """main 33eb80b's StreamingMoves._release (the pending sum computed in place)."""
    with _RELEASE_LOCK:
        pending = _pending(run)
        if not pending:
            return
        moving = [sum(axis) for axis in zip(*(f[0].target_planned for f in pending),
                                             strict=True)]
        if not let_go(moving, pending[-1][0].error_planned):
            return
        for f in pending:
            f[0].released = True
        run.overtaken = [f[0] for f in pending if not f[0].accepted_at]
        run.release_holds += 1
        self.mover.hold("released: the operator let go, the queued increments are "
                        "dropped")


def reference_on_sample(self, run, wrench_in_base) -> None:
    """main 33eb80b's StreamingMoves._release_on_sample: the pending increments and their
    sum computed again on every sample, under the lock."""
    if run.loop.mode != MODE_POSITION or run.ended is not None or not _pending(run):
        return
    force = [float(v) for v in wrench_in_base[:3]]     # on_sample hands a list in now
    reference_release(self, run, lambda moving, planned: run.loop.force_let_go(
        force, moving, planned))


def reference_watch(self, run, obs) -> None:
    """main 33eb80b's StreamingMoves._watch_release (the goal thread's watch)."""
    self._hold_overtaken(run)
    if not _pending(run):
        return
    reference_release(self, run, lambda moving, planned: run.loop.let_go(obs, moving,
                                                                         planned))


class World:
    """One runner with a position goal's run, its increments sent through the real
    ``_send`` to a fake bridge that leaves them pending until told."""

    def __init__(self, reference: bool, hold_ends: bool = True) -> None:
        self.runner, self.mover, _ = make(behaviour="pending", loop_mode="streaming",
                                          deadband_force=1.0)
        # As the bridge: a hold ends the queue (at once, or its answers come later).
        self.mover.hold_ends_pending = hold_ends
        if reference:
            runner = self.runner
            runner._release_on_sample = lambda run, w: reference_on_sample(runner, run, w)
            runner._watch_release = lambda run, obs=None: reference_watch(runner, run, obs)
        goal = Goal(MODE_POSITION)
        loop, loop_mode = self.runner._make_loop(goal, self.runner.config)
        self.run = _Run(goal, FakeHandle(), loop, time.monotonic(), time.time_ns(),
                        loop_mode)
        self.runner._run = self.run

    def holds(self) -> int:
        return self.mover.kinds().count("hold")

    def state(self) -> tuple:
        calls = self.mover.calls
        return (self.holds(), self.run.release_holds,
                tuple((c.released, c.event.is_set()) for c in calls),
                tuple(calls.index(c) for c in self.run.overtaken))


def script(seed: int, steps: int) -> list[tuple]:
    """A seeded stream of events: sends (1 or 2 in flight), acceptances, ends in any
    order (success or busy), the goal thread's reap and own watch, and samples of a push
    that is held, changes, turns and is let go (inside the deadband, or a fast fall)."""
    rng = np.random.default_rng(seed)
    events: list[tuple] = []
    push = np.zeros(3)
    levels = (0.0, 0.5, 3.0, 8.0, 20.0, 40.0)
    for _ in range(steps):
        r = rng.random()
        if r < 0.08:
            target = np.zeros(6)
            axes = rng.random(3) < 0.6
            target[:3] = np.where(axes, rng.choice((-1.0, 1.0), 3)
                                  * rng.uniform(1e-5, 3e-3, 3), 0.0)
            error = np.zeros(6)
            error[:3] = rng.choice((-1.0, 1.0), 3) * rng.choice(levels, 3)
            events.append(("send", target, error))
        elif r < 0.12:
            events.append(("accept", int(rng.integers(0, 4))))
        elif r < 0.18:
            events.append(("end", int(rng.integers(0, 4)), bool(rng.random() < 0.2)))
        elif r < 0.22:
            events.append(("reap",))
        elif r < 0.25:
            events.append(("watch",))
        else:
            if rng.random() < 0.1:      # the hand changes: a new push, a turn, a let-go
                push = rng.choice((-1.0, 1.0), 3) * rng.choice(levels, 3)
            noise = rng.normal(0.0, 0.3, 3)
            events.append(("sample", np.concatenate([push + noise, rng.normal(0, 0.05, 3)])))
    return events


def play(world: World, events: list[tuple]) -> list[tuple]:
    """Apply ``events`` to ``world``; the state after each event."""
    runner, run, mover = world.runner, world.run, world.mover
    log = []
    for event in events:
        kind = event[0]
        if kind == "send":
            if len(_pending(run)) < 2 and not any(f[0].released for f in run.flight):
                _, target, error = event
                with _RELEASE_LOCK:
                    runner._send(run, Increment(8, target.copy(), error.copy(), np.zeros(6)))
        elif kind in ("accept", "end"):
            pending = [c for c in mover.calls if not c.event.is_set()]
            if pending:
                call = pending[event[1] % len(pending)]
                if kind == "accept":
                    call.accepted()
                else:
                    call.done(MoveResult(False, 4, "busy") if event[2] else MoveResult(True))
        elif kind == "reap":
            runner._reap(run)
        elif kind == "watch":
            last = world.last
            runner._watch_release(run, Observation(
                last[:3], last[3:], np.zeros(6), np.zeros(6), 0.0, True, 1.0, last[:3],
                np.zeros(6)))
        else:
            world.last = event[1]
            runner.on_sample(event[1].copy())
        log.append(state_of(world, kind))
    return log


def state_of(world: World, kind: str) -> tuple:
    return (kind, *world.state())


@pytest.mark.parametrize("hold_ends", [True, False])
@pytest.mark.parametrize("seed", range(4))
def test_the_kept_release_view_gives_the_same_holds_at_the_same_samples(seed, hold_ends):
    events = script(seed, 6000)
    reference, kept = World(True, hold_ends), World(False, hold_ends)
    reference.last = kept.last = np.zeros(6)
    expected, got = play(reference, events), play(kept, events)
    first = next((i for i, (a, b) in enumerate(zip(expected, got, strict=True)) if a != b),
                 None)
    assert first is None, (f"event {first} ({events[first][0]}): reference "
                           f"{expected[first]}, kept view {got[first]}")
    holds = expected[-1][1]
    sends = len(reference.mover.calls)
    # The stream exercised the watch: many sends and release holds, and samples that saw
    # increments in flight without holding.
    assert sends > 100 and holds > 30, (sends, holds)


def test_the_view_follows_every_change_of_the_increments_in_flight():
    """A send, an end, a release hold and the goal thread replacing the list each give the
    view of the increments pending then (not the one kept from before)."""
    world = World(reference=False)
    runner, run = world.runner, world.run
    assert _release_view(run) is None
    with _RELEASE_LOCK:
        runner._send(run, Increment(8, np.array([1e-3, 0, 0, 0, 0, 0]),
                                    np.array([20.0, 0, 0, 0, 0, 0]), np.zeros(6)))
    assert _release_view(run) == ([1e-3, 0, 0, 0, 0, 0], [20.0, 0, 0, 0, 0, 0])
    with _RELEASE_LOCK:
        runner._send(run, Increment(8, np.array([0, -2e-3, 0, 0, 0, 0]),
                                    np.array([0, -30.0, 0, 0, 0, 0]), np.zeros(6)))
    assert _release_view(run) == ([1e-3, -2e-3, 0, 0, 0, 0], [0, -30.0, 0, 0, 0, 0])
    world.mover.calls[1].done(MoveResult(True))     # the newest ends first
    assert _release_view(run) == ([1e-3, 0, 0, 0, 0, 0], [20.0, 0, 0, 0, 0, 0])
    runner._reap(run)                               # the list replaced, same pending
    assert _release_view(run) == ([1e-3, 0, 0, 0, 0, 0], [20.0, 0, 0, 0, 0, 0])
    world.mover.calls[0].released = True            # a release hold took it
    assert _release_view(run) is None
    assert isinstance(runner, StreamingMoves)

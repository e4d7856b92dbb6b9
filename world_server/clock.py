"""When the world steps: the lockstep and realtime clocks and the agents' membership, as a
state machine without zenoh and without a World.

The world server's node turns what arrives into events (`Joined`, `Left`, `ActIn`, `Timer`),
hands each to `Clock.handle` with the time (an act to `Clock.act`, the same without the event
made), and carries out the commands it returns, in order: `Place` or `Remove` an agent's
robots, `Take` an act, `Step` a shard's `WorldLoop`, `Send` a sense, and `Ticked` when every
stepping shard has passed a tick. Tests drive it event by event
(``tests/world_server/test_clock.py``).

Shards: a shared arena is one shard; in an isolated arena an agent of ``own_shard_robots``
robots or more gets a shard (a World) of its own, and smaller agents share one (stepping a
World has a fixed cost). Before the first tick the clock waits for ``start_robots`` robots (at
most ``start_timeout_s``); robots that joined by then enter the world in robot-id order, so a
shared arena's run does not depend on which agent joined first.

The ``lockstep`` clock (DESIGN.md section 5). Per tick t of a shard:

1. membership changes are applied: an agent's token adds its robots, its loss removes them;
2. a batched sense of tick t goes to every agent of the shard in the barrier;
3. the shard waits for each of those agents' act of tick t, or ``act_timeout_s``: an agent
   that misses it leaves the barrier (its robots stand still) and gets a probe once a
   second, whose answer brings it back; an act of another tick, or a second one, is dropped;
4. once they are all in, and no shard in the barrier is still at an earlier tick, the shard
   steps and its senses of t + 1 go out at once.

So every shard of the barrier is at the barrier's tick or one ahead, and in an isolated arena
the world steps one agent's robots while the other agents are still computing their acts;
each robot still gets exactly one act per step, in order, so runs are the same.

The ``realtime`` clock ticks at ``rate_hz``: senses of tick t go to every agent, acts are
taken as they come (the latest command wins), and a period later every shard steps.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from swarm_protocol.drops import Drops
from swarm_protocol.errors import MessageError
from swarm_protocol.messages import Act

log = logging.getLogger("world_server")
# how often the lockstep clock looks at its timers (act timeouts, probes)
HOUSEKEEPING_S = 0.02
PROBE_EVERY_S = 1.0
SHARED = 0  # the shard of a shared arena
# whether every robot of an act is done, in one C call (ndarray.all() adds a Python wrapper,
# on every act)
_all = np.logical_and.reduce


# -- events ------------------------------------------------------------------------------------
# Events and commands are made on every act, so they are plain dataclasses: a frozen one's
# __init__ costs 0.46 us here, a plain one's 0.18. Nobody changes one once it is made.
@dataclass(slots=True)
class Joined:
    agent_id: str
    robot_ids: tuple[int, ...]


@dataclass(slots=True)
class Left:
    agent_id: str


@dataclass(slots=True)
class ActIn:
    agent_id: str
    act: Act


@dataclass(slots=True)
class Timer:
    pass


# -- commands ----------------------------------------------------------------------------------
@dataclass(slots=True)
class Place:
    """Add the agent's robots to `shard` (a new shard first if the node has none by that id)."""

    agent_id: str
    robot_ids: tuple[int, ...]
    shard: int
    incarnation: int


@dataclass(slots=True)
class Remove:
    agent_id: str
    shard: int
    last: bool  # the shard has no robot left and no one will join it: let it go


@dataclass(slots=True)
class Take:
    agent_id: str
    act: Act


@dataclass(slots=True)
class Step:
    shard: int
    tick: int


@dataclass(slots=True)
class Send:
    agent_id: str
    tick: int


@dataclass(slots=True)
class Ticked:
    tick: int


Command = Place | Remove | Take | Step | Send | Ticked


@dataclass
class Member:
    agent_id: str
    robot_ids: tuple[int, ...]
    shard: int
    in_barrier: bool = True
    sent_tick: int = -1  # the tick of the last sense sent to it
    deadline: float = math.inf  # when its act of `sent_tick` is overdue (lockstep)
    probed_at: float = -math.inf
    probe_tick: int = -1
    finished: bool = False  # its robots did all their evaluations: no senses, no waiting

    @property
    def stepping(self) -> bool:
        """In the lockstep barrier: its shard waits for its acts."""
        return self.in_barrier and not self.finished


@dataclass
class Shard:
    tick: int = 0  # the tick of its next step
    members: dict[str, Member] = field(default_factory=dict)
    waiting: set[str] = field(default_factory=set)  # sent a sense of `tick`, no act yet


class Clock:
    def __init__(
        self,
        *,
        clock: Literal["lockstep", "realtime"] = "lockstep",
        arena_mode: Literal["isolated", "shared"] = "isolated",
        act_timeout_s: float = 1.0,
        rate_hz: float = 50.0,
        own_shard_robots: int = 32,
        start_robots: int = 0,
        start_timeout_s: float = 60.0,
        epoch: int = 0,
        drops: Drops | None = None,
        now: float = 0.0,
    ) -> None:
        if clock not in ("lockstep", "realtime"):
            raise ValueError(f"clock must be lockstep or realtime, got {clock!r}")
        if own_shard_robots < 1 or rate_hz <= 0 or act_timeout_s <= 0:
            raise ValueError("need own_shard_robots >= 1, rate_hz > 0 and act_timeout_s > 0")
        self.lockstep = clock == "lockstep"
        self.shared = arena_mode == "shared"
        self.act_timeout_s, self.period_s = act_timeout_s, 1.0 / rate_hz
        self.own_shard_robots = own_shard_robots
        self.drops = drops or Drops(log)
        self.members: dict[str, Member] = {}
        self.robots: set[int] = set()  # every robot in the run, placed or waiting for the start
        self._finished = 0  # members whose robots did all their evaluations
        # every member's robots did all their evaluations: no shard steps again (`_recount`;
        # an attribute, not a property: the node looks at it after every event)
        self.all_finished = False
        self.shards: dict[int, Shard] = {SHARED: Shard()} if self.shared else {}
        self._next_shard = SHARED + 1
        self._pool: int | None = None  # an isolated arena's shard for agents of few robots
        self.tick = 0  # every stepping shard has stepped up to here
        # lockstep: the barrier tick is the lowest tick of the shards that wait for acts (those
        # with a member in the barrier); every such shard is at it or one ahead (`_advance`)
        self._stepping: set[int] = set()
        self._dirty: dict[int, None] = {}  # shards an event may have made ready, in order
        self._barrier: int | None = None  # the barrier tick `_advance` last saw
        self._epoch, self._joins = epoch, 0  # the incarnation a Sense carries: epoch + joins
        self.start_robots = start_robots
        self._start_by = now + start_timeout_s
        self._start_timeout_s = start_timeout_s
        self.started = start_robots <= 0
        self._queued: dict[str, tuple[int, ...]] = {}  # joined before the start
        self._housekeeping_at = now
        self._next_tick = now  # realtime: when the next tick is due
        self._sent_tick: int | None = None  # realtime: the tick whose senses are out

    # -- the interface -----------------------------------------------------------------------
    @property
    def agent_ids(self) -> list[str]:
        return sorted([*self.members, *self._queued])

    def next_timer(self) -> float:
        """When the node should hand in the next `Timer` (if no event comes first)."""
        if not self.started:
            return min(self._start_by, self._housekeeping_at)
        return self._housekeeping_at if self.lockstep else self._next_tick

    def handle(self, event: Joined | Left | ActIn | Timer, now: float) -> list[Command]:
        if isinstance(event, ActIn):
            return self.act(event.agent_id, event.act, now)
        out: list[Command] = []
        if isinstance(event, Joined):
            self._join(event.agent_id, event.robot_ids, now, out)
        elif isinstance(event, Left):
            self._leave(event.agent_id, out)
        else:
            self._timer(now, out)
        # with no shard to look at, nothing can step and the barrier has not moved (only a
        # change `_touch` records moves it): `_advance` would do nothing (most acts)
        if self._dirty and self.started and self.lockstep:
            self._advance(now, out)
        return out

    def act(self, agent_id: str, act: Act, now: float) -> list[Command]:
        """``handle(ActIn(agent_id, act), now)``, without the event made (the node's every
        act)."""
        out: list[Command] = []
        self._act(agent_id, act, now, out)
        if self._dirty and self.started and self.lockstep:
            self._advance(now, out)
        return out

    # -- membership --------------------------------------------------------------------------
    def _join(self, agent_id: str, robots: tuple[int, ...], now: float, out: list) -> None:
        if agent_id in self.members or agent_id in self._queued:
            self._leave(agent_id, out)  # a restarted agent: place its robots again
        taken = sorted(set(robots) & self.robots)
        if taken:
            self.drops.add(
                MessageError(
                    "robot-taken",
                    f"{agent_id} claims robots {taken}, already hosted by another agent",
                )
            )
            return
        self.robots.update(robots)
        log.info("agent %s joined with robots %s", agent_id, list(robots))
        if not self.started:
            self._queued[agent_id] = robots
            if len(self.robots) >= self.start_robots:
                self._start(now, out)
            return
        self._place(agent_id, robots, out)

    def _place(self, agent_id: str, robots: tuple[int, ...], out: list) -> None:
        if self.shared:
            shard_id = SHARED
        elif len(robots) < self.own_shard_robots:
            if self._pool is None:
                self._pool = self._new_shard()
            shard_id = self._pool
        else:
            shard_id = self._new_shard()
        shard = self.shards[shard_id]
        if shard_id not in self._stepping:  # nobody steps it: it starts at the barrier's tick
            barrier = self._barrier_tick()
            shard.tick = max(shard.tick, self.tick if barrier is None else barrier)
        self._joins += 1
        out.append(Place(agent_id, robots, shard_id, self._epoch + self._joins))
        member = Member(agent_id, robots, shard_id)
        self.members[agent_id] = member
        self._recount()
        shard.members[agent_id] = member
        self._touch(shard_id)

    def _recount(self) -> None:
        """The members or their finished ones changed."""
        self.all_finished = bool(self.members) and self._finished == len(self.members)

    def _new_shard(self) -> int:
        shard_id = self._next_shard
        self._next_shard += 1
        self.shards[shard_id] = Shard()
        return shard_id

    def _leave(self, agent_id: str, out: list) -> None:
        if agent_id in self._queued:
            self.robots.difference_update(self._queued.pop(agent_id))
            log.info("agent %s left before the start", agent_id)
            return
        m = self.members.pop(agent_id, None)
        if m is None:
            return
        shard = self.shards[m.shard]
        self.robots.difference_update(m.robot_ids)
        self._finished -= m.finished
        self._recount()
        del shard.members[agent_id]
        shard.waiting.discard(agent_id)
        last = m.shard != SHARED and m.shard != self._pool
        if last:
            del self.shards[m.shard]
        out.append(Remove(agent_id, m.shard, last))
        self._touch(m.shard)
        log.info("agent %s left (robots %s)", agent_id, list(m.robot_ids))

    def _start(self, now: float, out: list) -> None:
        """The first tick: robots that joined enter the world in robot-id order."""
        self.started = True
        queued, self._queued = self._queued, {}
        for agent_id, robots in sorted(queued.items(), key=lambda kv: min(kv[1])):
            self._place(agent_id, robots, out)
        self._next_tick = now
        if len(self.robots) >= self.start_robots:
            log.info("%d robots joined: the clock starts", len(self.robots))
        else:
            log.warning(
                "%d of %d robots joined within %.0f s: starting without the others",
                len(self.robots),
                self.start_robots,
                self._start_timeout_s,
            )

    def _set_barrier(self, m: Member, inside: bool) -> None:
        m.in_barrier = inside
        if not inside:
            self.shards[m.shard].waiting.discard(m.agent_id)
        self._touch(m.shard)

    def _touch(self, shard_id: int) -> None:
        """Its members or their barrier changed: recount it among the shards that wait for
        acts, and look at it again."""
        shard = self.shards.get(shard_id)
        if shard is not None and any(m.stepping for m in shard.members.values()):
            self._stepping.add(shard_id)
        else:
            self._stepping.discard(shard_id)
        # even a shard that went: the barrier may move with it (`handle` looks at no shard
        # when nothing is dirty)
        self._dirty[shard_id] = None

    def _barrier_tick(self) -> int | None:
        stepping = self._stepping
        if len(stepping) == 1:  # a shared arena, or one pool: no generator (every act)
            for s in stepping:
                return self.shards[s].tick
        return min(self.shards[s].tick for s in stepping) if stepping else None

    # -- acts --------------------------------------------------------------------------------
    def _act(self, agent_id: str, act: Act, now: float, out: list) -> None:
        m = self.members.get(agent_id)
        if m is None:
            self.drops.add(MessageError("unknown-agent", f"act from {agent_id}, not a member"))
            return
        shard = self.shards[m.shard]
        if self.lockstep:
            if act.tick != m.sent_tick or not m.in_barrier:
                if not m.in_barrier and act.tick == m.probe_tick:
                    self._rejoin(m)
                elif m.in_barrier:
                    self.drops.add(
                        MessageError(
                            "stale-act",
                            f"act of tick {act.tick} from {agent_id} at tick {m.sent_tick}",
                        )
                    )
                return  # else an older answer of a slow agent: wait for the probe's
            if agent_id not in shard.waiting:
                detail = f"a second act of tick {act.tick} from {agent_id}"
                self.drops.add(MessageError("duplicate-act", detail))
                return
        out.append(Take(agent_id, act))
        shard.waiting.discard(agent_id)
        done = act.done
        # its last robot first: one element costs 0.1 us, the reduce 1 us (every act)
        if not m.finished and (len(done) == 0 or done[-1]) and _all(done):
            # the agent now only waits for the observer: waiting for its acts would stall
            # every other robot for the act timeout
            m.finished = True
            self._finished += 1
            self._recount()
            self._set_barrier(m, False)
            log.info("agent %s finished: out of the barrier", agent_id)
        if not shard.waiting:  # the shard's last act of its tick: it may step now
            self._dirty[m.shard] = None

    def _rejoin(self, m: Member) -> None:
        """A member out of the barrier answered its probe: it is back from the next tick of
        its shard (whose commands of the probe's tick were zero: its robots stood still)."""
        shard = self.shards[m.shard]
        if m.shard not in self._stepping:
            # its shard stood still meanwhile: go on at the barrier's tick (the world's, if no
            # shard steps now), or the next one
            barrier = self._barrier_tick()
            shard.tick = max(shard.tick + 1, self.tick if barrier is None else barrier)
        self._set_barrier(m, True)
        log.info("agent %s is back in the barrier", m.agent_id)

    # -- lockstep ----------------------------------------------------------------------------
    def _advance(self, now: float, out: list) -> None:
        """Step every shard that can, each followed at once by its senses for the next tick,
        until none can."""
        while True:
            barrier = self._barrier_tick()
            if barrier != self._barrier:
                # the last shard of that tick stepped, or left; or every member was out of the
                # barrier (their shards stood still, probed on), and the first back finds it on
                # at a later tick: the world's tick follows, or a shard placed now would start
                # behind ticks already passed
                if barrier is not None and barrier > self.tick:
                    self._ticked(barrier - 1, out)
                self._barrier = barrier
                self._dirty.update(dict.fromkeys(self.shards))  # every shard may be ready now
            if not self._dirty:
                return
            shard_id, _ = self._dirty.popitem()
            shard = self.shards.get(shard_id)
            if shard is None:
                continue
            self._send_due(shard, now, out)
            if shard.waiting or shard_id not in self._stepping or shard.tick != barrier:
                continue
            out.append(Step(shard_id, shard.tick))
            shard.tick += 1
            self._send_due(shard, now, out)  # before any other shard steps: its agents compute

    def _send_due(self, shard: Shard, now: float, out: list) -> None:
        """A sense of the shard's tick to every member of the barrier that has none yet."""
        tick, waiting, deadline = shard.tick, shard.waiting, now + self.act_timeout_s
        for m in shard.members.values():
            # `Member.stepping` and `_send`, inline: a pool's every member, every tick
            if m.in_barrier and not m.finished and m.sent_tick != tick:
                m.sent_tick = tick
                out.append(Send(m.agent_id, tick))
                waiting.add(m.agent_id)
                m.deadline = deadline

    def _send(self, m: Member, tick: int, out: list) -> None:
        m.sent_tick = tick
        out.append(Send(m.agent_id, tick))

    def _ticked(self, tick: int, out: list) -> None:
        self.tick = max(self.tick, tick + 1)
        out.append(Ticked(tick))

    def _timer(self, now: float, out: list) -> None:
        if not self.started:
            if now >= self._start_by:
                self._start(now, out)
            else:
                self._housekeeping_at = now + HOUSEKEEPING_S
                return
        if not self.lockstep:
            if now >= self._next_tick:
                self._realtime_tick(now, out)
            return
        if now < self._housekeeping_at:
            return
        self._housekeeping_at = now + HOUSEKEEPING_S
        self._expire(now)
        self._probe(now, out)

    def _expire(self, now: float) -> None:
        for m in list(self.members.values()):
            if m.stepping and m.agent_id in self.shards[m.shard].waiting and now >= m.deadline:
                self._set_barrier(m, False)
                log.warning(
                    "agent %s missed tick %d: out of the barrier until it answers",
                    m.agent_id,
                    m.sent_tick,
                )

    def _probe(self, now: float, out: list) -> None:
        """One probe a second to each member out of the barrier: its answer brings it back
        (more could fill a frozen agent's queue and block us). A probe's tick is one no
        earlier sense to that member had, so a late act is not taken for its answer: a
        shard nobody steps moves on by one tick first (its robots stand still)."""
        for m in self.members.values():
            if m.in_barrier or m.finished or now - m.probed_at < PROBE_EVERY_S:
                continue
            shard = self.shards[m.shard]
            if shard.tick <= m.sent_tick:
                if m.shard in self._stepping:
                    continue  # its shard steps: probe at its next tick
                shard.tick = m.sent_tick + 1
            m.probed_at, m.probe_tick = now, shard.tick
            self._send(m, shard.tick, out)

    # -- realtime ----------------------------------------------------------------------------
    def _realtime_tick(self, now: float, out: list) -> None:
        """Every shard steps with its robots' latest commands, then the next tick's senses go
        out to every member that has not finished."""
        if self._sent_tick is not None:
            tick = self._sent_tick
            for shard_id, shard in self.shards.items():
                shard.tick = tick
                out.append(Step(shard_id, tick))
                shard.tick = tick + 1
            self._ticked(tick, out)
            self._sent_tick = None
        members = [m for m in self.members.values() if not m.finished]
        if not members:  # idle: no catching up on the ticks nobody was there for
            self._next_tick = now + self.period_s
            return
        self._next_tick += self.period_s
        for m in members:
            self._send(m, self.tick, out)
        self._sent_tick = self.tick

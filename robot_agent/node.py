"""A robot agent process: K robots' brains (robots I .. I+K-1) answering the world's senses.

Per received `Sense`: the `AgentBatch` answers with an `Act`, published at once; evaluations
that ended are checkpointed (atomically, with their unacknowledged reports and, under
protocol ``embodied``, the pose the robot's next evaluation starts from, which the world
sends at an evaluation's end) and then reported. Checkpoints go to the robot's run directory
under ``--checkpoint-dir`` (``<arena>/<fitness>/run-<NN>/state-a.bin`` and ``state-b.bin``,
the layout of an in-process experiment).

A restarted agent resumes from its checkpoints and publishes the last reports again (the
observer keeps one row per robot and evaluation). Whenever the world places its robots
anew (the agent's first sense, a world restart, a rejoin: the sense's incarnation changes),
the evaluations in flight restart from their last boundary, and embodied robots are first
put back where that boundary says: the agent answers with a placement act and repeats it
until the world's next sense confirms the poses. Discovery robots with ``inherit = "swarm"``
publish their table every ``share_every`` evaluations and merge the tables others publish.
The liveliness token (lease 1 s) names the robots this agent hosts.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import sys
import time
from pathlib import Path

import numpy as np
import zenoh

from robot_agent.agent import AgentBatch, AgentConfig, FitnessConfig, robot_seed
from robot_agent.controller import ControllerConfig
from robot_agent.evolution import EvolutionConfig
from robot_agent.fitness import FITNESSES
from robot_agent.fitness.discovery import DiscoveryFitness
from robot_agent.sms_table import SmsTable
from robot_agent.turn import CompiledTurn
from swarm_protocol import codec
from swarm_protocol import node as znode
from swarm_protocol.config import DEFAULT_ARENA, RunConfig, load_toml, sections
from swarm_protocol.drops import Drops
from swarm_protocol.errors import ConfigError, MessageError, SwarmError
from swarm_protocol.files import EXIT_WRITE_FAILED, Checkpoints, run_directory
from swarm_protocol.keys import Keys, agent_id_of, check_id
from swarm_protocol.messages import Act, EvalReport, Sense, SmsShare
from swarm_protocol.outbox import Outbox
from swarm_protocol.robot import RobotConfig
from swarm_protocol.served import setting, sms_every
from swarm_protocol.tickwire import ActWriter, SenseReader

log = logging.getLogger("robot_agent")
LEASE_MS = 1000
# reports kept per robot for an observer that is away (about 150 bytes each, and they ride in
# the robot's checkpoint): 10,000 evaluations of downtime before the oldest go
PENDING_PER_ROBOT = 10_000


class AgentNode:
    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        agent: AgentBatch,
        *,
        agent_id: str,
        checkpoint_dir: Path | None,
        arena: str = DEFAULT_ARENA,
    ) -> None:
        self.session, self.keys, self.agent = session, keys, agent
        self.agent_id = agent_id
        self.stopping = False
        self.observer_wait_s = 120.0  # how long finished robots wait for the observer's word
        self.drops = Drops(log)
        self.unpublished: dict[int, list[EvalReport]] = {}  # checkpointed, not yet published
        self._control: queue.SimpleQueue = queue.SimpleQueue()  # observer, progress, tables
        ids = agent.robot_ids
        # the per-tick messages, read and written in one compiled call each (tickwire)
        self._senses, self._acts = SenseReader(ids), ActWriter(ids)
        # and, where the batch allows (curiosity, discovery), the whole common turn in one
        # compiled call (robot_agent.turn)
        self._turn = CompiledTurn(agent, self._senses, self._acts)
        self.checkpoints = (
            None
            if checkpoint_dir is None
            else [
                Checkpoints(run_directory(checkpoint_dir, arena, agent.fitness_names[row], rid))
                for row, rid in enumerate(ids)
            ]
        )
        # what to roll back to when the world cuts an evaluation short: each robot's state at
        # its last evaluation boundary (initial, resumed, or last checkpointed), and under
        # protocol embodied where its next evaluation starts (None: wherever the world says)
        self.boundary = [agent.get_state(row) for row in range(agent.k)]
        self.pose: list[list[float] | None] = [None] * agent.k
        self._incarnation: int | None = None
        self._placing: np.ndarray | None = None  # poses asked for, not yet confirmed
        # every report not yet acknowledged by the observer, re-sent if it restarts or if it
        # is overdue (`_resend_overdue`)
        self.outbox: Outbox[EvalReport] = Outbox(PENDING_PER_ROBOT * len(ids))
        self._progress: dict[int, int] | None = None
        self._resend_at = 0.0
        put = self._control.put
        self._progress_sub = session.declare_subscriber(
            keys.observer_progress, lambda s: put(("progress", s.payload.to_bytes()))
        )
        self._observer = session.liveliness().declare_subscriber(
            keys.observer_alive,
            lambda s: put(("observer", s.kind == zenoh.SampleKind.PUT)),
            history=True,
        )
        self._act_pub = session.declare_publisher(
            keys.act(agent_id), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._eval_pubs = {r: session.declare_publisher(keys.eval(r)) for r in ids}
        # the sms of recorded evaluations, for the observer's recording (never re-sent: a
        # lost one costs a picture, not a result)
        self._cluster_pubs = (
            {r: session.declare_publisher(keys.clusters(r)) for r in ids}
            if agent.record_sms_every
            else {}
        )
        self._sense_sub = session.declare_subscriber(
            keys.sense(agent_id), zenoh.handlers.FifoChannel(256)
        )
        self._discovery = [
            g
            for g in agent.groups
            if isinstance(g.fitness, DiscoveryFitness) and g.fitness.config.inherit == "swarm"
        ]
        self._sms_pubs = {}
        self._sms_sub = None
        if self._discovery:
            self._sms_pubs = {
                int(ids[r]): session.declare_publisher(keys.sms(ids[r]))
                for g in self._discovery
                for r in g.rows
            }
            self._sms_sub = session.declare_subscriber(
                keys.all_sms, lambda s: put(("sms", str(s.key_expr), s.payload.to_bytes()))
            )
        self._sms_in: list[tuple[str, bytes]] = []
        self._token = None

    # -- control events, handled between senses -------------------------------------------------
    def _handle_control(self) -> None:
        control = self._control  # only this thread takes from it
        # checked before each take: an Empty raised every tick costs a swarm's agent 15-20 us
        while not control.empty():
            event = control.get_nowait()
            if event[0] == "progress":
                try:
                    self._progress = codec.decode(event[1], "progress").rows
                except MessageError as err:
                    self.drops.add(err)
                    continue
                self.outbox.acknowledge(self._progress)
            elif event[0] == "observer":
                if event[1]:  # a (re)started observer: every report it has not acknowledged
                    for rid, _, report in self.outbox.observer_came():
                        self._eval_pubs[rid].put(codec.encode(report))
                else:
                    self.outbox.observer_went()
            else:
                self._sms_in.append(event[1:])

    def _resend_overdue(self, now: float) -> None:
        """Once a second: send again the reports the observer has long left unconfirmed (lost
        on the way, most likely; see `Outbox`)."""
        self._resend_at = now + 1.0
        overdue = self.outbox.overdue(now)
        for rid, _, report in overdue:
            self._eval_pubs[rid].put(codec.encode(report))
        if overdue:
            log.info("re-sent %d reports the observer has not confirmed", len(overdue))

    # -- checkpoints ----------------------------------------------------------------------------
    def resume(self) -> None:
        if self.checkpoints is None:
            return
        for row, rid in enumerate(self.agent.robot_ids):
            done, raw = self.checkpoints[row].read()
            if raw is None:
                continue
            saved = codec.unpackb(raw)
            self.agent.set_state(row, saved["agent"])
            self.boundary[row] = saved["agent"]
            self.pose[row] = saved.get("pose")
            reports = [EvalReport(**r) for r in saved["reports"]]
            self.unpublished[rid] = reports
            for r in reports:
                self.outbox.add(rid, r.evaluation, r, time.monotonic())
            log.info("robot %d resumes at evaluation %d", rid, done)

    def _checkpoint(self, reports: list[EvalReport], sense: Sense) -> None:
        by_robot: dict[int, list[EvalReport]] = {}
        for r in reports:
            by_robot.setdefault(r.robot_id, []).append(r)
        for rid, reps in by_robot.items():
            self.unpublished[rid] = reps
            for r in reps:
                if not self.outbox.add(rid, r.evaluation, r, time.monotonic()):
                    self.drops.add(
                        MessageError(
                            "report-unacknowledged",
                            f"the observer has acknowledged none of the last "
                            f"{self.outbox.pending.limit} reports; the oldest are no longer "
                            "kept for it",
                        )
                    )
            row = self.agent.robot_ids.index(rid)
            self.boundary[row] = self.agent.get_state(row)
            if sense.start_pose is not None and np.isfinite(sense.start_pose[row]).all():
                self.pose[row] = sense.start_pose[row].tolist()
            if self.checkpoints is None:
                continue
            # the unacknowledged reports travel with the checkpoint, so a restarted agent can
            # still give them to an observer that was away
            saved = {
                "agent": self.boundary[row],
                "pose": self.pose[row],
                "reports": [r.__dict__ for r in self.outbox.of(rid)],
            }
            self.checkpoints[row].write(int(self.agent.evaluation[row]), codec.packb(saved))

    def _publish_outbox(self) -> None:
        for rid, reps in self.unpublished.items():
            for r in reps:
                self._eval_pubs[rid].put(codec.encode(r))
        self.unpublished = {}

    # -- placement ------------------------------------------------------------------------------
    def _placed(self, sense: Sense) -> bool:
        """Whether the robots stand where their evaluations start, so the agent may act on
        this sense. A new incarnation (the world placed them anew) rolls every robot back to
        its last boundary; then, and until the world confirms them (the poses come back as
        the sense's start pose), embodied robots are asked back to their boundary poses."""
        if sense.incarnation != self._incarnation:
            if self._incarnation is not None:
                for row in range(self.agent.k):
                    self.agent.set_state(row, self.boundary[row])
                log.info(
                    "the world placed robots %s again: evaluations restart from evaluation %s",
                    list(self.agent.robot_ids),
                    self.agent.evaluation.tolist(),
                )
            self._incarnation = sense.incarnation
            poses = [p if p is not None else [np.nan] * 3 for p in self.pose]
            wanted = np.array(poses, dtype=float)
            self._placing = wanted if np.isfinite(wanted).any() else None
            if self._placing is not None:
                log.info(
                    "asking the world to put robots %s back where their evaluations start",
                    [r for r, p in zip(self.agent.robot_ids, self.pose, strict=True) if p],
                )
        elif self._placing is not None and sense.start_pose is not None:
            asked = np.isfinite(self._placing).all(axis=1)
            if np.array_equal(sense.start_pose[asked], self._placing[asked]):
                self._placing = None
        if self._placing is None:
            return True
        k = self.agent.k
        place = Act(sense.tick, self.agent.robot_ids, np.zeros((k, 2)),
                    self.agent.evaluation.copy(), np.full(k, -1, np.int64),
                    self.agent.done.copy(), self._placing)  # fmt: skip
        self._act_pub.put(codec.encode(place))
        return False

    # -- swarm sharing of discovery tables ------------------------------------------------------
    def _share(self, reports: list[EvalReport]) -> None:
        if not self._discovery:
            return
        incoming, self._sms_in = self._sms_in, []
        for key, payload in incoming:
            try:
                rid = self.keys.robot_of(key, "sms")
                msg = codec.decode(payload, "sms", robot_id=rid)
                table = SmsTable.from_bytes(msg.table)
                fit = self._discovery[0].fitness
                if table.dim != fit.context.sms_dim or table.epsilon != fit.config.epsilon:
                    raise ValueError(
                        f"a table of dimension {table.dim} at epsilon "
                        f"{table.epsilon} cannot join ours"
                    )
            except (MessageError, ValueError) as err:
                self.drops.add(
                    err
                    if isinstance(err, MessageError)
                    else MessageError("bad-sms-table", str(err))
                )
                continue
            for g in self._discovery:
                for r, row in enumerate(g.rows):
                    if self.agent.robot_ids[row] != rid:  # every swarm member but the source
                        g.fitness.absorb(r, rid, table)
        every = self._discovery[0].fitness.config.share_every
        for rep in reports:
            if (rep.evaluation + 1) % every:
                continue
            for g in self._discovery:
                for r, row in enumerate(g.rows):
                    rid = self.agent.robot_ids[row]
                    if rid == rep.robot_id:
                        own = g.fitness.shared_table(r).to_bytes()
                        msg = SmsShare(rid, rep.evaluation, own)
                        self._sms_pubs[rid].put(codec.encode(msg))

    # -- the loop ---------------------------------------------------------------------------------
    def serve(self) -> None:
        robots = self.agent.robot_ids
        turn = self._turn
        self._token = self.session.liveliness().declare_token(
            self.keys.agent_alive(self.agent_id, robots)
        )
        self._publish_outbox()
        # what every tick uses, fetched once: in a swarm each attribute a tick reads is a
        # cache miss (benchmarks.md, "an agent's tick without its glue")
        recv, put, control = self._sense_sub.recv, self._act_pub.put, self._control
        while not self.stopping:
            try:
                sample = recv()
            except zenoh.ZError:
                return  # the session was closed: we are stopping
            payload = sample.payload.to_bytes()
            # each check made inline first: a call costs an agent of a swarm 10-20 us a tick
            if not control.empty():
                self._handle_control()
            if (now := time.monotonic()) >= self._resend_at:
                self._resend_overdue(now)
            out = sense = None
            if turn.eligible and self._placing is None and self._incarnation is not None:
                # the common turn, compiled
                sense, out, reports = turn.turn(payload, self._incarnation)
                if sense is None and out is not None:
                    # nothing but the common turn ran: no report, trace or end is due
                    put(out)
                    continue
            if out is None:
                turn.unbind()  # the Python path may replace an array the turn has bound
                if sense is None:
                    try:
                        # its arrays are the reader's, valid until the next read: the turn is
                        # done with them by then
                        sense = self._senses.read(payload)
                    except MessageError as err:
                        self.drops.add(err)
                        continue
                if (
                    sense.incarnation != self._incarnation or self._placing is not None
                ) and not self._placed(sense):
                    continue
                act, reports = self.agent.act(sense, copy=False)  # encoded at once
                out = self._acts.write(act)
            put(out)
            if reports:
                self._checkpoint(reports, sense)
                self._publish_outbox()
                self._share(reports)
            if self.agent.sms_traces:
                for trace in self.agent.sms_traces:
                    self._cluster_pubs[trace.robot_id].put(codec.encode(trace))
                self.agent.sms_traces.clear()
            if self.agent.finished:
                log.info(
                    "robots %s finished their %d evaluations",
                    list(robots),
                    self.agent.config.evaluations,
                )
                self._linger()
                return

    def _linger(self) -> None:
        """Stay until the observer has written every evaluation of our robots (re-sending if
        it restarts meanwhile), so the last reports are not lost with this process."""
        deadline = time.monotonic() + self.observer_wait_s
        want = self.agent.config.evaluations
        while not self.stopping and time.monotonic() < deadline:
            self._handle_control()
            if (now := time.monotonic()) >= self._resend_at:
                self._resend_overdue(now)
            rows = self._progress
            if rows is not None and all(rows.get(r, 0) >= want for r in self.agent.robot_ids):
                return
            time.sleep(0.1)
        if not self.stopping:
            log.warning("leaving without the observer's word that every report arrived")


def main(argv: list[str] | None = None) -> int:
    p = znode.node_parser("python -m robot_agent", __doc__, role="client")
    p.add_argument("--robot-id", type=int, required=True, help="the first robot hosted")
    p.add_argument("--robots", type=int, default=1, help="K robots: robot-id .. robot-id+K-1")
    p.add_argument(
        "--fitness",
        default=None,
        choices=sorted(FITNESSES),
        help="default: the [swarm] fitness of the config the world serves",
    )
    p.add_argument(
        "--checkpoint-dir",
        type=Path,
        default=None,
        help="root of the run directories (<arena>/<fitness>/run-<NN>) the checkpoints go to",
    )
    p.add_argument(
        "--observer-wait",
        type=float,
        default=120.0,
        help="seconds a finished agent waits for the observer to confirm its reports",
    )
    p.add_argument("--agent-id", default=None, help="default: agent-<robot-id>")
    args = p.parse_args(argv)
    znode.setup_logging(args.log_level, f"agent-{args.robot_id}")
    session = None
    try:
        if args.robots < 1 or args.robot_id < 0:
            raise ValueError("--robots must be >= 1 and --robot-id >= 0")
        ids = list(range(args.robot_id, args.robot_id + args.robots))
        agent_id = check_id(args.agent_id or agent_id_of(args.robot_id), "agent id")
        keys = Keys(args.run_id)
        mine = load_toml(args.config) if args.config else None
        session = znode.open_session(
            znode.options_from_args(args, role="client", lease_ms=LEASE_MS)
        )
        tables, where = znode.run_config(session, keys, mine, args)
        parts = sections(
            tables,
            where,
            {
                "run": RunConfig,
                "robot": RobotConfig,
                "controller": ControllerConfig,
                "evolution": EvolutionConfig,
                "fitness": FitnessConfig,
            },
        )
        run, robot = parts["run"], parts["robot"]
        cfg = AgentConfig(
            run.evaluations, run.steps, parts["controller"], parts["evolution"], parts["fitness"]
        )
        fitness = setting(tables, "swarm", "fitness", args.fitness, option="--fitness")
        if fitness not in FITNESSES:
            raise ConfigError(f"which fitness? {fitness!r} is not one of {sorted(FITNESSES)}")
        arena = tables.get("world", {}).get("arena", DEFAULT_ARENA)
        agent = AgentBatch(
            ids,
            [fitness] * len(ids),
            [robot_seed(run.seed, r) for r in ids],
            config=cfg,
            robot=robot,
            record_sms_every=sms_every(tables),
        )
    except (SwarmError, ValueError, ConnectionError) as exc:
        print(f"robot_agent: {exc}", file=sys.stderr)
        if session is not None:
            session.close()
        return 2
    try:
        node = AgentNode(
            session, keys, agent, agent_id=agent_id, checkpoint_dir=args.checkpoint_dir,
            arena=arena,
        )  # fmt: skip
        node.observer_wait_s = args.observer_wait
        node.resume()
        if agent.done.all():
            log.info("robots %s had already finished", ids)
            return 0

        def stop() -> None:
            node.stopping = True
            session.close()  # unblocks recv()

        znode.on_stop(stop)
        try:
            node.serve()
        except zenoh.ZError:
            if not node.stopping:
                raise
            # the signal closed the session mid-tick: the last checkpoint stands
        except OSError as exc:  # a full disk or a vanished run directory
            log.error("cannot write a checkpoint (%s); stopping with the last one intact", exc)
            return EXIT_WRITE_FAILED
        return 0 if agent.done.all() else 1
    finally:
        with contextlib.suppress(zenoh.ZError):  # already closed by the signal handler
            session.close()

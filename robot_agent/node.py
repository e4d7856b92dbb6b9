"""A robot agent process: K robots' brains (robots I .. I+K-1) answering the world's senses.

Per received `Sense`: the `AgentBatch` answers with an `Act`, published at once; evaluations
that ended are checkpointed (atomically, with their unpublished reports) and then reported.
A restarted agent resumes from its checkpoints and publishes the last reports again (the
observer keeps one row per robot and evaluation). Discovery robots with ``inherit = "swarm"``
publish their table every ``share_every`` evaluations and merge the tables others publish.
The liveliness token (lease 1 s) names the robots this agent hosts.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import signal
import sys
import threading
import time
from pathlib import Path

import zenoh

from robot_agent.agent import AgentBatch, AgentConfig, FitnessConfig, robot_seed
from robot_agent.controller import ControllerConfig
from robot_agent.evolution import EvolutionConfig
from robot_agent.fitness import FITNESSES
from robot_agent.fitness.discovery import DiscoveryFitness
from robot_agent.sms_table import SmsTable
from swarm_protocol import codec
from swarm_protocol import node as znode
from swarm_protocol.config import RunConfig, load_sections
from swarm_protocol.errors import MessageError, SwarmError
from swarm_protocol.files import EXIT_WRITE_FAILED, write_atomic
from swarm_protocol.keys import Keys, check_id
from swarm_protocol.messages import EvalReport, Sense, SmsShare
from swarm_protocol.pending import Pending
from swarm_protocol.robot import RobotConfig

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
    ) -> None:
        self.session, self.keys, self.agent = session, keys, agent
        self.agent_id = agent_id
        self.checkpoint_dir = checkpoint_dir
        self.stopping = False
        self.observer_wait_s = 120.0  # how long finished robots wait for the observer's word
        self.drops: dict[str, int] = {}
        self.outbox: dict[int, list[EvalReport]] = {}
        self._sms_in: queue.SimpleQueue = queue.SimpleQueue()
        ids = agent.robot_ids
        # what to roll back to when the world cuts an evaluation short: each robot's state at
        # its last evaluation boundary (initial, resumed, or last checkpointed)
        self.boundary = [agent.get_state(row) for row in range(agent.k)]
        self._incarnation: int | None = None
        # every report not yet acknowledged by the observer, re-sent if it restarts or if it
        # is overdue (`_resend_overdue`)
        self._pending: Pending[EvalReport] = Pending(PENDING_PER_ROBOT * len(ids))
        self._acked: dict[int, int] | None = None
        self._resend_at = 0.0
        self._observer_joined = threading.Event()
        # resending overdue reports is for an observer that is there and missed them: one that
        # is away gets every report it lacks when it comes back (`_resend`). A count, not a
        # flag: a restarted observer's token may appear before its old one is gone
        self._observers = 0
        self._progress: dict[int, int] | None = None
        self._progress_sub = session.declare_subscriber(keys.observer_progress, self._on_progress)
        self._observer = session.liveliness().declare_subscriber(
            keys.observer_alive, self._on_observer, history=True
        )
        self._act_pub = session.declare_publisher(
            keys.act(agent_id), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._eval_pubs = {r: session.declare_publisher(keys.eval(r)) for r in ids}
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
            self._sms_sub = session.declare_subscriber(keys.all_sms, self._on_sms)
        self._token = None

    def _on_progress(self, sample: zenoh.Sample) -> None:
        try:
            self._progress = codec.decode(sample.payload.to_bytes(), "progress").rows
        except MessageError as err:
            self._drop(err)

    def _on_observer(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self._observers += 1
            self._observer_joined.set()
        else:
            self._observers = max(self._observers - 1, 0)

    def _on_sms(self, sample: zenoh.Sample) -> None:
        self._sms_in.put((str(sample.key_expr), sample.payload.to_bytes()))

    def _drop(self, err: MessageError) -> None:
        if err.kind not in self.drops:
            log.warning("dropping a bad message (%s): %s", err.kind, err.detail)
        self.drops[err.kind] = self.drops.get(err.kind, 0) + 1

    # -- checkpoints ----------------------------------------------------------------------------
    def _path(self, robot_id: int) -> Path:
        return self.checkpoint_dir / f"robot-{robot_id}.ckpt"

    def resume(self) -> None:
        if self.checkpoint_dir is None:
            return
        self.checkpoint_dir.mkdir(parents=True, exist_ok=True)
        for row, rid in enumerate(self.agent.robot_ids):
            path = self._path(rid)
            if not path.exists():
                continue
            saved = codec.unpackb(path.read_bytes())
            self.agent.set_state(row, saved["agent"])
            self.boundary[row] = saved["agent"]
            self.outbox[rid] = [EvalReport(**r) for r in saved["reports"]]
            for r in self.outbox[rid]:
                self._pending.add(rid, r.evaluation, r, time.monotonic())
            log.info("robot %d resumes at evaluation %d", rid, int(self.agent.evaluation[row]))

    def _checkpoint(self, reports: list[EvalReport]) -> None:
        by_robot: dict[int, list[EvalReport]] = {}
        for r in reports:
            by_robot.setdefault(r.robot_id, []).append(r)
        self._acknowledge()
        for rid, reps in by_robot.items():
            self.outbox[rid] = reps
            for r in reps:
                added = self._pending.add(rid, r.evaluation, r, time.monotonic())
                if not added and self._pending.evicted == 1:
                    log.warning(
                        "the observer has acknowledged none of the last %d reports; "
                        "the oldest are no longer kept for it",
                        self._pending.limit,
                    )
            row = self.agent.robot_ids.index(rid)
            self.boundary[row] = self.agent.get_state(row)
            if self.checkpoint_dir is None:
                continue
            # the unacknowledged reports travel with the checkpoint, so a restarted agent can
            # still give them to an observer that was away
            unacked = [r.__dict__ for r in self._pending.of(rid)]
            write_atomic(
                self._path(rid), codec.packb({"agent": self.boundary[row], "reports": unacked})
            )

    def _acknowledge(self) -> None:
        rows = self._progress
        if rows is not None and rows is not self._acked:
            self._pending.acknowledge(rows)
            self._acked = rows

    def _publish_outbox(self) -> None:
        for rid, reps in self.outbox.items():
            for r in reps:
                self._eval_pubs[rid].put(codec.encode(r))
        self.outbox = {}

    def _resend(self) -> None:
        """A (re)started observer asked: send every report it has not acknowledged again."""
        self._observer_joined.clear()
        self._acknowledge()
        for rid, _, report in self._pending:
            self._eval_pubs[rid].put(codec.encode(report))

    def _resend_overdue(self, now: float) -> None:
        """Once a second: send again the reports the observer has long left unconfirmed (lost
        on the way, most likely; see `Pending`)."""
        self._resend_at = now + 1.0
        if not self._observers:
            return
        self._acknowledge()
        overdue = self._pending.overdue(now)
        for rid, _, report in overdue:
            self._eval_pubs[rid].put(codec.encode(report))
        if overdue:
            log.info("re-sent %d reports the observer has not confirmed", len(overdue))

    def _roll_back_if_replaced(self, sense: Sense) -> None:
        """The world placed our robots again (it restarted, or we rejoined): the evaluations
        in flight were cut short, so every robot restarts from its last boundary."""
        if self._incarnation is None:
            self._incarnation = sense.incarnation
            return
        if sense.incarnation == self._incarnation:
            return
        self._incarnation = sense.incarnation
        for row in range(self.agent.k):
            self.agent.set_state(row, self.boundary[row])
        log.info(
            "the world placed robots %s again: evaluations restart from evaluation %s",
            list(self.agent.robot_ids),
            self.agent.evaluation.tolist(),
        )

    # -- swarm sharing of discovery tables ------------------------------------------------------
    def _share(self, reports: list[EvalReport]) -> None:
        if not self._discovery:
            return
        while True:
            try:
                key, payload = self._sms_in.get_nowait()
            except queue.Empty:
                break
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
                self._drop(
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
        self._token = self.session.liveliness().declare_token(
            self.keys.agent_alive(self.agent_id, robots)
        )
        self._publish_outbox()
        while not self.stopping:
            try:
                sample = self._sense_sub.recv()
            except zenoh.ZError:
                return  # the session was closed: we are stopping
            try:
                sense = codec.decode(sample.payload.to_bytes(), "sense", robot_ids=robots)
            except MessageError as err:
                self._drop(err)
                continue
            assert isinstance(sense, Sense)
            if self._observer_joined.is_set():
                self._resend()
            elif (now := time.monotonic()) >= self._resend_at:
                self._resend_overdue(now)
            self._roll_back_if_replaced(sense)
            act, reports = self.agent.act(sense)
            self._act_pub.put(codec.encode(act))
            if reports:
                self._checkpoint(reports)
                self._publish_outbox()
                self._share(reports)
            if act.done.all():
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
            if self._observer_joined.is_set():
                self._resend()
            elif (now := time.monotonic()) >= self._resend_at:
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
    p.add_argument("--fitness", required=True, choices=sorted(FITNESSES))
    p.add_argument("--config", type=Path, default=None, help="the run's config.toml")
    p.add_argument("--checkpoint-dir", type=Path, default=None)
    p.add_argument(
        "--observer-wait",
        type=float,
        default=120.0,
        help="seconds a finished agent waits for the observer to confirm its reports",
    )
    p.add_argument("--agent-id", default=None, help="default: agent-<robot-id>")
    args = p.parse_args(argv)
    znode.setup_logging(args.log_level, f"agent-{args.robot_id}")
    try:
        parts = load_sections(
            args.config,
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
        if args.robots < 1 or args.robot_id < 0:
            raise ValueError("--robots must be >= 1 and --robot-id >= 0")
        ids = list(range(args.robot_id, args.robot_id + args.robots))
        agent_id = check_id(args.agent_id or f"agent-{args.robot_id}", "agent id")
        agent = AgentBatch(
            ids,
            [args.fitness] * len(ids),
            [robot_seed(run.seed, r) for r in ids],
            config=cfg,
            robot=robot,
        )
        keys = Keys(args.run_id)
        session = znode.open_session(
            znode.options_from_args(args, role="client", lease_ms=LEASE_MS)
        )
    except (SwarmError, ValueError, ConnectionError) as exc:
        print(f"robot_agent: {exc}", file=sys.stderr)
        return 2
    try:
        node = AgentNode(
            session, keys, agent, agent_id=agent_id, checkpoint_dir=args.checkpoint_dir
        )
        node.observer_wait_s = args.observer_wait
        node.resume()
        if agent.done.all():
            log.info("robots %s had already finished", ids)
            return 0

        def stop(signum: int, frame: object) -> None:
            node.stopping = True
            session.close()  # unblocks recv()

        signal.signal(signal.SIGINT, stop)
        signal.signal(signal.SIGTERM, stop)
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

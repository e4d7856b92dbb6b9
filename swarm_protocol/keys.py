"""Every Zenoh key expression of a run, built in this one module.

Layout (DESIGN.md section 5), under ``swarm/<run_id>/``:

==========================================  ==================  ==============================
key                                         from -> to          payload
==========================================  ==================  ==============================
``agent/<agent_id>/sense``                  world -> agent      `Sense` (batched, K robots)
``agent/<agent_id>/act``                    agent -> world      `Act` (batched, K robots)
``robot/<robot_id>/eval``                   agent -> observer   `EvalReport`
``robot/<robot_id>/trace``                  world -> observer   `Trace` of an evaluation
``robot/<robot_id>/sms``                    agent -> agents     `SmsShare` (discovery, swarm)
``robot/<robot_id>/clusters``               agent -> observer   `SmsTrace` (recorded evaluations)
``world/status``                            world -> all        `WorldStatus` (every second)
``world/snapshot``                          world -> observer   `WorldSnapshot` (decimated)
``world/config``                            world (queryable)   `ServedConfig`: the run's config
``alive/world``                             world (liveliness)
``alive/agent/<agent_id>/<robot ids>``      agent (liveliness)  robot ids joined by ``,``
``observer/progress``                       observer -> agents  `ObserverProgress` (per second)
``alive/observer``                          observer (liveliness): its (re)appearance asks the
                                            world and agents to re-send recent results
==========================================  ==================  ==============================

Ids are checked: a run or agent id is 1-64 characters of ``[A-Za-z0-9_.-]`` (no ``/`` and no
Zenoh wildcard can slip into a key); a robot id is an integer in [0, 1e6).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from swarm_protocol.errors import MessageError

_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
MAX_ROBOT_ID = 1_000_000


def check_id(value: str, what: str) -> str:
    if not isinstance(value, str) or not _ID.match(value):
        raise ValueError(
            f"{what} must be 1-64 characters of letters, digits, '_', '.', '-'; got {value!r}"
        )
    return value


def check_robot_id(value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < MAX_ROBOT_ID:
        raise ValueError(f"a robot id must be an integer in [0, {MAX_ROBOT_ID}), got {value!r}")
    return value


def agent_id_of(first_robot: int) -> str:
    """The default id of the agent whose first hosted robot is `first_robot`."""
    return f"agent-{check_robot_id(first_robot)}"


def agent_plan(agents: int, robots_per_agent: int) -> dict[str, tuple[int, ...]]:
    """The agents of a launched run and the robots each hosts: agent i of K robots is
    ``agent-<i K>`` with robots ``i K .. i K + K - 1`` (the launcher's and the secured
    deployment's one rule)."""
    if agents < 1 or robots_per_agent < 1:
        raise ValueError(f"need >= 1 agent of >= 1 robot, got {agents} x {robots_per_agent}")
    k = robots_per_agent
    return {agent_id_of(i * k): tuple(range(i * k, (i + 1) * k)) for i in range(agents)}


@dataclass(frozen=True)
class Keys:
    """The keys of one run."""

    run_id: str

    def __post_init__(self) -> None:
        check_id(self.run_id, "run id")

    @property
    def root(self) -> str:
        return f"swarm/{self.run_id}"

    def sense(self, agent_id: str) -> str:
        return f"{self.root}/agent/{check_id(agent_id, 'agent id')}/sense"

    def act(self, agent_id: str) -> str:
        return f"{self.root}/agent/{check_id(agent_id, 'agent id')}/act"

    @property
    def all_acts(self) -> str:
        return f"{self.root}/agent/*/act"

    def eval(self, robot_id: int) -> str:
        return f"{self.root}/robot/{check_robot_id(robot_id)}/eval"

    def trace(self, robot_id: int) -> str:
        return f"{self.root}/robot/{check_robot_id(robot_id)}/trace"

    def sms(self, robot_id: int) -> str:
        return f"{self.root}/robot/{check_robot_id(robot_id)}/sms"

    def clusters(self, robot_id: int) -> str:
        return f"{self.root}/robot/{check_robot_id(robot_id)}/clusters"

    @property
    def all_clusters(self) -> str:
        return f"{self.root}/robot/*/clusters"

    @property
    def all_evals(self) -> str:
        return f"{self.root}/robot/*/eval"

    @property
    def all_traces(self) -> str:
        return f"{self.root}/robot/*/trace"

    @property
    def all_sms(self) -> str:
        return f"{self.root}/robot/*/sms"

    @property
    def status(self) -> str:
        return f"{self.root}/world/status"

    @property
    def world_config(self) -> str:
        return f"{self.root}/world/config"

    @property
    def snapshot(self) -> str:
        return f"{self.root}/world/snapshot"

    @property
    def world_alive(self) -> str:
        return f"{self.root}/alive/world"

    def agent_alive(self, agent_id: str, robot_ids: tuple[int, ...]) -> str:
        ids = ",".join(str(check_robot_id(r)) for r in robot_ids)
        return f"{self.root}/alive/agent/{check_id(agent_id, 'agent id')}/{ids}"

    @property
    def observer_progress(self) -> str:
        return f"{self.root}/observer/progress"

    @property
    def observer_alive(self) -> str:
        return f"{self.root}/alive/observer"

    @property
    def all_agents_alive(self) -> str:
        return f"{self.root}/alive/agent/**"

    # -- parsing the keys of received samples -------------------------------------------------
    def agent_of(self, key: str, suffix: str) -> str:
        """The agent id in ``swarm/<run>/agent/<agent_id>/<suffix>``."""
        parts = str(key).split("/")
        if (
            len(parts) != 5
            or parts[:3] != ["swarm", self.run_id, "agent"]
            or parts[4] != suffix
            or not _ID.match(parts[3])
        ):
            raise MessageError("foreign-key", f"unexpected key {key!r}")
        return parts[3]

    def robot_of(self, key: str, suffix: str) -> int:
        """The robot id in ``swarm/<run>/robot/<robot_id>/<suffix>``."""
        parts = str(key).split("/")
        if (
            len(parts) != 5
            or parts[:3] != ["swarm", self.run_id, "robot"]
            or parts[4] != suffix
            or not (parts[3].isascii() and parts[3].isdigit())  # not "²": int() refuses it
            or int(parts[3]) >= MAX_ROBOT_ID
        ):
            raise MessageError("foreign-key", f"unexpected key {key!r}")
        return int(parts[3])

    def parse_agent_alive(self, key: str) -> tuple[str, tuple[int, ...]]:
        parts = str(key).split("/")
        if (
            len(parts) != 6
            or parts[:4] != ["swarm", self.run_id, "alive", "agent"]
            or not _ID.match(parts[4])
        ):
            raise MessageError("foreign-key", f"unexpected liveliness key {key!r}")
        try:
            robots = tuple(check_robot_id(int(r)) for r in parts[5].split(","))
        except ValueError:
            raise MessageError("foreign-key", f"bad robot ids in {key!r}") from None
        return parts[4], robots

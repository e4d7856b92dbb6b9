"""The messages of the wire contract, as frozen typed objects.

The agent core takes a `Sense` and returns an `Act`, whether Zenoh or the in-process runner
delivers them. Units (see `swarm_protocol.robot`): lengths in maze units, y axis down, angles
in degrees, a positive rotation turning clockwise on screen.

Per tick, for the K robots one agent process hosts (in ``robot_ids`` order):

- `Sense` (world -> agent): ``readings`` (K, 8) IR readings in [0, 1], rays in the order of
  `world_server.sensors` (left, front-left, front x2, front-right, right, back x2), 1 =
  nothing in range; ``incarnation`` changes whenever the world (re)places the agent's robots
  (a world restart, a rejoin), telling the agent that an evaluation in flight was cut short;
  ``translation_units`` and ``rotation_deg`` (K,) achieved by the previous
  step (after contacts; zero at a robot's first tick); ``xy`` (K, 2) the robot's position after
  the previous step, sent only to robots whose fitness needs it (novelty), NaN for the others;
  ``start_pose`` (K, 3) = x, y, heading in radians: under protocol ``embodied``, in the sense
  that follows the end of a robot's evaluation, the pose its next evaluation starts from (NaN
  rows for robots whose evaluation did not just end; None when none did). The agent keeps it
  in its checkpoint, for its robots' sake, never for their fitness.
- `Act` (agent -> world): ``commands`` (K, 2) = translation (units/step) and rotation
  (degrees/step); ``evaluation`` and ``step`` (K,) say which evaluation and which of its T
  steps the command belongs to (the world ends an evaluation after applying step T-1);
  ``done`` (K,) marks robots that finished their budget (their command is zero);
  ``place`` (K, 3), when not None: an agent that resumes embodied robots from their
  checkpoints asks the world to put them back where their evaluation starts (x, y, heading in
  radians; NaN rows: leave the robot where it is). Such an act has step -1 and zero commands:
  the robots stand still for that step and are placed after it, so the next sense reads the
  restored poses.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from swarm_protocol import PROTOCOL_VERSION


class Sense(NamedTuple):
    """world -> agent, every tick (a named tuple: built every tick, so it must be cheap)."""

    tick: int
    robot_ids: tuple[int, ...]
    readings: np.ndarray
    translation_units: np.ndarray
    rotation_deg: np.ndarray
    xy: np.ndarray | None = None
    incarnation: int = 0  # changes when the world restarts or places the robots again
    start_pose: np.ndarray | None = None
    version: int = PROTOCOL_VERSION


class Act(NamedTuple):
    """agent -> world, every tick."""

    tick: int
    robot_ids: tuple[int, ...]
    commands: np.ndarray
    evaluation: np.ndarray
    step: np.ndarray
    done: np.ndarray
    place: np.ndarray | None = None
    version: int = PROTOCOL_VERSION


@dataclass(frozen=True)
class EvalReport:
    """agent -> observer, at the end of each evaluation of one robot."""

    robot_id: int
    evaluation: int
    tick: int
    fitness: float
    parent_fitness: float  # what the offspring had to beat
    sigma: float  # the ES step size after the update
    outcome: str  # "first", "accepted" or "rejected"
    restarted: bool
    restarts: int
    sms_count: int  # -1 for fitnesses that do not cluster
    version: int = PROTOCOL_VERSION


@dataclass(frozen=True)
class TraceMessage:
    """world -> observer, at the end of each evaluation of one robot: what the world saw."""

    robot_id: int
    evaluation: int
    tick: int
    fine_cells: np.ndarray  # uint16 ids of the fine visit grid (world_server.trace)
    fine_steps: np.ndarray  # uint16: the steps spent in each of those cells
    end_xy: tuple[float, float]
    end_heading_rad: float
    goal_distance_units: float
    goal_reached: bool
    path_units: float
    # (T, 2) float32: the robot's position after each step, only for the evaluations the
    # recording shows on the trajectory (``[swarm] record_sms_every``); None for the others
    path_xy: np.ndarray | None = None
    version: int = PROTOCOL_VERSION


@dataclass(frozen=True)
class SmsTrace:
    """agent -> observer, at the end of a recorded evaluation (every ``[swarm] record_sms_every``
    evaluations) of a robot whose fitness clusters: which sensori-motor state each step
    joined, and the robot's table of states after the evaluation."""

    robot_id: int
    evaluation: int
    clusters: np.ndarray  # (T,) uint16: the index in the table of the state step t joined
    centroids: np.ndarray  # (p, d) float32: the table's centroids
    counts: np.ndarray  # (p,) int64: their visit counts after the evaluation
    inherited: int  # the first `inherited` states came with the table (discovery), the rest new
    version: int = PROTOCOL_VERSION


@dataclass(frozen=True)
class SmsShare:
    """agent -> agents: a robot's discovery table, for inheritance ``swarm``."""

    robot_id: int
    evaluation: int
    table: bytes  # robot_agent.sms_table.SmsTable.to_bytes()
    version: int = PROTOCOL_VERSION


@dataclass(frozen=True)
class WorldSnapshot:
    """world -> observer, every few ticks: where every robot is."""

    tick: int
    robot_ids: tuple[int, ...]
    xy: np.ndarray  # (N, 2)
    heading_rad: np.ndarray  # (N,)
    readings: np.ndarray | None = None  # (N, 8) what each robot's rays read at that tick
    version: int = PROTOCOL_VERSION


@dataclass(frozen=True)
class WorldStatus:
    """world -> all, every second: membership, progress and dropped-message counters."""

    tick: int
    robot_ids: tuple[int, ...]
    agents: tuple[str, ...]
    ticks_per_s: float
    clock: str
    drops: dict[str, int]
    tick_ms_p50: float = 0.0  # duration of a tick (sense out to step done) over the last second
    tick_ms_p99: float = 0.0
    epoch: int = 0  # random per world process: a new one says the world restarted
    version: int = PROTOCOL_VERSION


@dataclass(frozen=True)
class ObserverProgress:
    """observer -> world and agents, every second: for each robot, n such that its
    evaluations 0..n-1 are all written. Senders keep what they sent until it is acknowledged
    here (to re-send it to a restarted observer), and a finished agent leaves once its last
    reports are safe."""

    rows: dict[int, int]
    version: int = PROTOCOL_VERSION


def config_hash(tables: dict) -> str:
    """SHA-256 of the canonical JSON (keys sorted) of a config's tables: the same tables give
    the same hash on every host, whatever their file's layout or comments."""
    text = json.dumps(tables, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class ServedConfig:
    """world -> any node, the answer to a query on ``world/config``: the tables of the run's
    config.toml as the world runs it, and their `config_hash`."""

    tables: dict
    sha256: str
    version: int = PROTOCOL_VERSION

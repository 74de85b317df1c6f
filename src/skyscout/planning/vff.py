"""The 3-D virtual force field local planner (dissertation §4.5, eqs. 12-15) with local-minimum escape.

Notation (world ENU, metres): p the vehicle position, g the goal, e = g - p, D = |e|; o_i the occupied voxel
centres within the influence radius R of p, d_i = |p - o_i|, d_min = min_i d_i. Gains and radii are in
``VffConfig``. The formulas as implemented (docs/planning.md derives and discusses them):

* eq. 12, attractive force:        F_a = k_a e / D
* eq. 13, repulsive contribution:  f_i = (1/d_i - 1/R) / d_i^2 * (p - o_i) / d_i         (d_i < R)
* eq. 14, normalised repulsion:    n_r = sum_i W f_i / |sum_i W f_i|,   W = diag(1, 1, w_z)
                                   rho = (1/d_min - 1/R) / (1/r_s - 1/R)    (1 at r_s, 0 at R)
* eq. 15, resultant:               F = F_a + k_r lambda rho n_r,  lambda = min(1, D / goal_relief) (or 1)

The sum of eq. 13 gives the direction only (eq. 14): a wall of a thousand voxels and a single voxel at the
same distance push equally hard, so the force does not depend on the map resolution; the strength comes
from the nearest voxel. The next waypoint is p + s F/|F| with s = min(step, D), halved while the waypoint
would come within the vehicle radius of a voxel (hard limit); yaw along the step or towards the goal.

Local minima (a wall square to the goal, a U-shaped trap, an obstacle exactly in line): a *stall* is
|F| < stall_force k_a, a held waypoint, or a progress towards the goal over the last ``stall_window`` steps
below ``stall_progress_ratio`` of the path the vehicle flew over that window (the positions passed to
``step``: in closed loop the vehicle covers far less than one ``step_m`` per call, so the nominal path
stall_window * step_m would call slow but steady flight a stall). The escape is wall
following (a Bug2-like boundary walk): the step direction is the wall tangent t = sigma n_r x z_up on a
turning side sigma chosen once per escape (the goal's side; a tie goes to the side with fewer voxels, then
left), plus a radial term holding ``follow_distance_m`` to the nearest voxel. The vehicle leaves the wall
when it is ``leave_margin_m`` closer to the goal than at the stall and the straight way to the goal is
clear; it gives up (status STUCK) after ``max_escape_steps``. ``VffPlanner.stats`` counts stalls, escapes
and failures for the mission report.
"""

from __future__ import annotations

import enum
import logging
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from skyscout.errors import InputError
from skyscout.planning.config import VffConfig
from skyscout.planning.reachability import ObstacleIndex, as_point

__all__ = ["VffForces", "VffPlanner", "VffStats", "VffStatus", "VffStep", "vff_forces"]

log = logging.getLogger(__name__)

_UP = np.array([0.0, 0.0, 1.0])
_TINY = 1e-9


@dataclass(frozen=True, slots=True)
class VffForces:
    """Eqs. 12-15 at one position. Vectors (3,) world; ``repulsive`` = k_r lambda rho n_r."""

    attractive: np.ndarray  # F_a, eq. 12
    repulsive: np.ndarray  # k_r lambda rho n_r, eq. 15's second term
    resultant: np.ndarray  # F, eq. 15
    direction: np.ndarray  # n_r, eq. 14, |n_r| <= 1 (zeros when no voxel is within R)
    rho: float  # eq. 14 nearest-voxel strength
    nearest_m: float  # d_min (inf when no voxel is within R)
    n_obstacles: int  # voxels within R


def _repulsion(p: np.ndarray, near: np.ndarray, cfg: VffConfig) -> tuple[np.ndarray, float, float]:
    """(n_r, rho, d_min) of eqs. 13-14 for the (K, 3) voxels ``near`` (all within R of p)."""
    if len(near) == 0:
        return np.zeros(3), 0.0, math.inf
    diff = p - near  # (K, 3) from voxel to vehicle
    d = np.sqrt(np.einsum("ij,ij->i", diff, diff))
    d = np.maximum(d, _TINY)
    big_r = cfg.influence_radius_m
    m = np.maximum(1.0 / d - 1.0 / big_r, 0.0) / (d * d)  # eq. 13 magnitudes |f_i|
    total = (m / d) @ diff  # sum_i f_i
    total[2] *= cfg.vertical_weight
    m_sum = float(m.sum())
    d_min = float(d.min())
    rho = max(0.0, (1.0 / d_min - 1.0 / big_r) / (1.0 / cfg.safety_radius_m - 1.0 / big_r))
    if m_sum <= 0.0:
        return np.zeros(3), rho, d_min
    return total / m_sum, rho, d_min  # eq. 14: |n_r| <= 1, = 1 when every voxel pushes the same way


def vff_forces(position_m: np.ndarray, goal_m: np.ndarray, obstacles: ObstacleIndex,
               config: VffConfig | None = None) -> VffForces:
    """The virtual force field (eqs. 12-15) at ``position_m`` towards ``goal_m`` (both (3,) world)."""
    cfg = config or VffConfig()
    p = as_point(position_m, "position_m")
    g = as_point(goal_m, "goal_m")
    return _forces(p, g, obstacles.within(p, cfg.influence_radius_m), cfg)


def _forces(p: np.ndarray, g: np.ndarray, near: np.ndarray, cfg: VffConfig) -> VffForces:
    e = g - p
    dist = float(np.linalg.norm(e))
    f_a = cfg.attractive_gain * e / dist if dist > _TINY else np.zeros(3)  # eq. 12
    n_r, rho, d_min = _repulsion(p, near, cfg)  # eqs. 13-14
    relief = min(1.0, dist / cfg.goal_relief_m) if cfg.goal_relief_m > 0 else 1.0
    f_r = cfg.repulsive_gain * relief * rho * n_r
    return VffForces(f_a, f_r, f_a + f_r, n_r, rho, d_min, len(near))  # eq. 15


class VffStatus(str, enum.Enum):
    """What the planner is doing at this step."""

    MOVING = "moving"  # following the force field (eq. 15)
    ESCAPING = "escaping"  # wall following out of a local minimum
    REACHED = "reached"  # within goal_tolerance_m of the goal: the waypoint is the goal
    STUCK = "stuck"  # the escape failed: holding position until a new goal


@dataclass(frozen=True, slots=True)
class VffStep:
    """One planner output: the next waypoint (3,) world and its yaw, with diagnostics."""

    waypoint_m: np.ndarray
    yaw_rad: float  # ENU yaw (0 = +x, counter-clockwise)
    status: VffStatus
    force: np.ndarray  # the direction command: eq. 15's F, or the escape's wall-following vector
    step_m: float  # |waypoint - position|
    nearest_m: float  # position to the nearest voxel within R (inf: none)
    distance_to_goal_m: float
    stalled: bool  # a stall was detected at this step (an escape starts)


@dataclass
class VffStats:
    """Counters since the planner was made (the mission reports them)."""

    steps: int = 0
    stalls: int = 0  # stalls detected (each starts an escape when escape != "none")
    escapes: int = 0  # escapes that left the wall closer to the goal
    escape_failures: int = 0  # escapes that ran out of steps (-> STUCK)
    escape_steps: int = 0  # steps spent wall following
    hard_limit_hits: int = 0  # steps shortened by the vehicle-radius limit
    goals_reached: int = 0


class VffPlanner:
    """Stateful VFF local planner: ``set_obstacles`` once per map update, ``step`` once per waypoint."""

    def __init__(self, config: VffConfig | None = None, obstacles: ObstacleIndex | None = None) -> None:
        self.config = config or VffConfig()
        self.obstacles = obstacles if obstacles is not None else ObstacleIndex(np.zeros((0, 3)))
        self.stats = VffStats()
        self._goal: np.ndarray | None = None
        self._yaw = 0.0
        self._reset_goal_state()

    # --- state ----------------------------------------------------------------------------------

    def _reset_goal_state(self) -> None:
        self._history: deque[tuple[float, np.ndarray]] = deque(maxlen=self.config.stall_window + 1)
        self._escaping = False
        self._stuck = False
        self._side = 1.0  # +1: turn left (wall on the right), -1: turn right
        self._stall_distance = math.inf
        self._escape_count = 0
        self._last_normal = np.zeros(3)
        self._reached = False

    def set_obstacles(self, obstacles: ObstacleIndex | np.ndarray) -> None:
        """New map: an ``ObstacleIndex`` (shared with the reachability check) or (N, 3) occupied centres."""
        self.obstacles = obstacles if isinstance(obstacles, ObstacleIndex) else ObstacleIndex(obstacles)

    def set_goal(self, goal_m: np.ndarray) -> None:
        """A new goal: clears the stall window, an escape in progress and STUCK (the counters stay)."""
        self._goal = as_point(goal_m, "goal_m")
        self._reset_goal_state()

    @property
    def goal_m(self) -> np.ndarray | None:
        return None if self._goal is None else self._goal.copy()

    @property
    def escaping(self) -> bool:
        return self._escaping

    # --- the step -------------------------------------------------------------------------------

    def step(self, position_m: np.ndarray, goal_m: np.ndarray | None = None) -> VffStep:
        """Next waypoint from ``position_m`` (3,) towards the goal (``goal_m``, or the one set before).

        A ``goal_m`` farther than goal_tolerance_m from the current goal is a new goal (``set_goal``).
        """
        cfg = self.config
        p = as_point(position_m, "position_m")
        if goal_m is not None:
            g = as_point(goal_m, "goal_m")
            if self._goal is None or np.linalg.norm(g - self._goal) > cfg.goal_tolerance_m:
                self.set_goal(g)
        if self._goal is None:
            raise InputError("VffPlanner.step needs a goal (pass goal_m or call set_goal first)")
        g = self._goal
        self.stats.steps += 1
        dist = float(np.linalg.norm(g - p))
        near = self.obstacles.within(p, cfg.influence_radius_m)
        forces = _forces(p, g, near, cfg)

        if dist <= cfg.goal_tolerance_m:
            if not self._reached:
                self._reached = True
                self.stats.goals_reached += 1
            self._history.clear()
            self._escaping = False
            return self._output(p, g.copy(), forces.resultant, VffStatus.REACHED, forces.nearest_m, dist, False)
        if self._stuck:
            return self._output(p, p.copy(), np.zeros(3), VffStatus.STUCK, forces.nearest_m, dist, False)

        if self._escaping and self._leave(p, g, dist):
            self._escaping = False
            self.stats.escapes += 1
            self._history.clear()
            log.info("VFF: escape %d left the wall %.2f m from the goal after %d steps",
                     self.stats.escapes, dist, self._escape_count)

        stalled = False
        if not self._escaping:
            nominal = cfg.step_m if forces.n_obstacles else cfg.open_step_m  # faster where nothing repels
            waypoint, step = self._advance(p, forces.resultant, min(nominal, dist))
            self._history.append((dist, p))
            stalled = self._stalled(forces, step)
            if stalled and cfg.escape == "wall_follow" and forces.n_obstacles > 0:
                self._start_escape(p, g, near, forces, dist)
            elif stalled:
                self.stats.stalls += 1
                self._history.clear()
                log.info("VFF: stall %d at %s (escape off)", self.stats.stalls, np.round(p, 2))
            if not self._escaping:
                return self._output(p, waypoint, forces.resultant, VffStatus.MOVING, forces.nearest_m, dist,
                                    stalled)

        # wall following
        self._escape_count += 1
        self.stats.escape_steps += 1
        if self._escape_count > cfg.max_escape_steps:
            self._escaping = False
            self._stuck = True
            self.stats.escape_failures += 1
            log.warning("VFF: escape failed after %d steps at %s; holding until a new goal",
                        cfg.max_escape_steps, np.round(p, 2))
            return self._output(p, p.copy(), np.zeros(3), VffStatus.STUCK, forces.nearest_m, dist, stalled)
        direction = self._follow_direction(forces)
        waypoint, _ = self._advance(p, direction, cfg.step_m)
        return self._output(p, waypoint, direction, VffStatus.ESCAPING, forces.nearest_m, dist, stalled)

    # --- pieces ---------------------------------------------------------------------------------

    def _output(self, p: np.ndarray, waypoint: np.ndarray, force: np.ndarray, status: VffStatus,
                nearest: float, dist: float, stalled: bool) -> VffStep:
        move = waypoint - p
        if self.config.yaw == "goal" and self._goal is not None:
            heading = self._goal - p
        else:
            heading = move if np.hypot(move[0], move[1]) > _TINY else force
        if math.hypot(heading[0], heading[1]) > 1e-6:
            self._yaw = math.atan2(heading[1], heading[0])
        return VffStep(waypoint, self._yaw, status, np.asarray(force, dtype=np.float64).copy(),
                       float(np.linalg.norm(move)), nearest, dist, stalled)

    def _advance(self, p: np.ndarray, direction: np.ndarray, step: float) -> tuple[np.ndarray, float]:
        """p + step * direction / |direction|, halved while the waypoint would come closer to a voxel than
        ``waypoint_clearance_m`` (unless it moves away from the nearest one)."""
        cfg = self.config
        norm = float(np.linalg.norm(direction))
        if norm < _TINY or step <= 0:
            return p.copy(), 0.0
        u = direction / norm
        here = float(self.obstacles.nearest_m(p[None])[0])
        limit = cfg.waypoint_clearance_m
        s = step
        shortened = False
        while s >= cfg.min_step_m - 1e-12:
            w = p + s * u
            there = float(self.obstacles.nearest_m(w[None])[0])
            if there >= limit or there > here:  # clear, or moving away when already too close
                if shortened:
                    self.stats.hard_limit_hits += 1
                return w, s
            s *= 0.5
            shortened = True
        self.stats.hard_limit_hits += 1
        return p.copy(), 0.0

    def _stalled(self, forces: VffForces, step: float) -> bool:
        cfg = self.config
        if step <= 0.0 or float(np.linalg.norm(forces.resultant)) < cfg.stall_force * cfg.attractive_gain:
            return True
        if len(self._history) <= cfg.stall_window:
            return False
        progress = self._history[0][0] - self._history[-1][0]
        pts = np.array([h[1] for h in self._history])
        path = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
        if path < cfg.min_step_m:  # commanded to move but not moving (pinned): no progress to speak of
            return progress < cfg.min_step_m
        return progress < cfg.stall_progress_ratio * path

    def _start_escape(self, p: np.ndarray, g: np.ndarray, near: np.ndarray, forces: VffForces,
                      dist: float) -> None:
        cfg = self.config
        self.stats.stalls += 1
        self._escaping = True
        self._escape_count = 0
        self._stall_distance = dist
        self._history.clear()
        normal = _horizontal_unit(forces.direction)
        if not np.any(normal):  # balanced surroundings: face the goal
            normal = _horizontal_unit(-forces.attractive)
        self._last_normal = normal
        left = np.cross(normal, _UP)  # tangent turning left (wall on the right)
        if cfg.escape_side != "auto":
            self._side = 1.0 if cfg.escape_side == "left" else -1.0
        else:
            goal_side = float(left @ _horizontal_unit(g - p))
            if abs(goal_side) > 0.05:
                self._side = 1.0 if goal_side > 0 else -1.0
            else:  # symmetric: the side with fewer voxels, then left
                lateral = (near - p) @ left
                n_left, n_right = int((lateral > 1e-6).sum()), int((lateral < -1e-6).sum())
                self._side = -1.0 if n_right < n_left else 1.0
        log.info("VFF: stall %d at %s, %.2f m from the goal (|F| %.3f); wall following to the %s",
                 self.stats.stalls, np.round(p, 2), dist, float(np.linalg.norm(forces.resultant)),
                 "left" if self._side > 0 else "right")

    def _follow_direction(self, forces: VffForces) -> np.ndarray:
        """Wall tangent on the chosen side plus a radial term holding follow_distance_m."""
        cfg = self.config
        normal = _horizontal_unit(forces.direction) if forces.n_obstacles else np.zeros(3)
        if np.any(normal):
            self._last_normal = normal
            gap = forces.nearest_m
        else:  # lost the wall (rounding a thin end): turn back towards where it was
            normal = self._last_normal
            gap = cfg.influence_radius_m
        tangent = self._side * np.cross(normal, _UP)
        radial = cfg.follow_gain * (cfg.follow_distance_m - gap) * normal
        return tangent + radial

    def _leave(self, p: np.ndarray, g: np.ndarray, dist: float) -> bool:
        """Bug2-like leave condition: closer than at the stall by leave_margin_m and the way is clear."""
        cfg = self.config
        if dist > self._stall_distance - cfg.leave_margin_m:
            return False
        look = min(dist, cfg.influence_radius_m)
        n = max(2, math.ceil(look / (0.5 * cfg.vehicle_radius_m)) + 1)
        samples = p + np.linspace(0.0, look, n)[:, None] * ((g - p) / dist)
        return bool(self.obstacles.nearest_m(samples[1:]).min() > cfg.safety_radius_m)


def _horizontal_unit(v: np.ndarray) -> np.ndarray:
    h = np.array([v[0], v[1], 0.0])
    n = float(np.linalg.norm(h))
    return h / n if n > _TINY else np.zeros(3)

"""The exploration mission of §5.2.2 as a state machine over the NavStack and an Autopilot.

Take off to 1 m, turn 360 deg to see the surroundings, explore (frontiers chosen by the three criteria of
§4.4, reached through the virtual force field of §4.5), return to the take-off point, land. The mission
only sends commands (``goto``, ``land``) to the autopilot; it sees the vehicle through the position the
caller gives it (the fused estimate, or the truth in the ``groundtruth`` estimator mode).
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

from skyscout.autopilot.base import Autopilot
from skyscout.config import MissionConfig
from skyscout.explore.selection import FrontierSelector, Outcome
from skyscout.geometry import wrap_angle

if TYPE_CHECKING:
    from skyscout.config import Settings
    from skyscout.explore.frontiers import FrontierResult
    from skyscout.planning.route import RouteCheck
    from skyscout.planning.safety import ReactiveStop
    from skyscout.planning.vff import VffStep
    from skyscout.slam.mapping import OccupancyGrid2D


class MissionStack(Protocol):
    """What the mission asks of the onboard stack (``NavStack`` implements it; tests give small fakes)."""

    settings: Settings  # the mission reads ``settings.explore`` (the selector's config)
    grid: OccupancyGrid2D | None  # the planner's 2-D grid (None before the first map)
    stop: ReactiveStop  # the reactive stop (§4.5): latched, released by a new target
    last_vff: VffStep | None  # the VFF's last step

    def update_map(self) -> OccupancyGrid2D | None:
        """Bring ``grid`` (and the planner's obstacles) up to date with the map."""

    def detect_frontiers(self, position_m: np.ndarray) -> FrontierResult | None:
        """§4.4 WFD from ``position_m`` (3,); None while there is no free cell to start from."""

    def is_reachable(self, goal_xy_m: np.ndarray, z_m: float) -> bool:
        """§4.5: no occupied voxel at the goal."""

    def plan(self, position_m: np.ndarray, goal_m: np.ndarray) -> VffStep:
        """§4.5 eqs. 12-15: the VFF's next waypoint towards ``goal_m``."""

    def route(self, start_xy_m: np.ndarray, goal_xy_m: np.ndarray) -> np.ndarray | None:
        """(K, 2) sub-goals through known free space to ``goal_xy_m``; None without a grid or a route."""

    def route_check(self, start_xy_m: np.ndarray) -> RouteCheck | None:
        """Which goals a route with the least clearance reaches from ``start_xy_m``; None without a grid."""

    def set_motion_path(self, path_world_m: np.ndarray | None) -> None:
        """(K, 3) world path the vehicle is about to fly (the reactive stop's corridor), or None."""

log = logging.getLogger(__name__)


class Phase(str, enum.Enum):
    PREFLIGHT = "preflight"
    TAKEOFF = "takeoff"
    SPIN = "spin"
    EXPLORE = "explore"
    RETURN = "return"
    LAND = "land"
    DONE = "done"


@dataclass
class MissionCounters:
    """What happened, for metrics.json."""

    goals: list[dict] = field(default_factory=list)  # chosen frontier goals
    waypoints: list[tuple[float, float, float, float, float, str]] = field(default_factory=list)
    given_up: int = 0  # goals abandoned without reaching them (deferred for a retry, see FrontierSelector)
    unreachable_on_way: int = 0  # goals the §4.5 check refused on a map updated on the way there
    goal_timeouts: int = 0
    reactive_stops: int = 0
    odometry_losses: int = 0  # losses longer than max_lost_s, and bursts of flaky_losses short ones
    flaky_holds: int = 0  # ... of which bursts of short losses (flaky tracking)
    recovered: int = 0  # ... after which the odometry came back and the mission went on
    landed_on_loss: int = 0
    explore_started_s: float | None = None
    explore_done_s: float | None = None
    failures: list[dict] = field(default_factory=list)  # every give-up: goal, why, time
    # frontiers left when exploration ended, each {goal_xy, size_m, status, why}: status "abandoned" (failed
    # explore.max_attempts times), "unreachable" (no route with the minimum clearance, or occupied voxels at
    # its goal, §4.5) or "reachable" (a route ends within goal_reached_m of some of its cells: not complete)
    frontiers_left: list[dict] = field(default_factory=list)

    @property
    def frontiers_abandoned(self) -> list[dict]:
        """The frontiers left that exploration did not finish: abandoned, or still reachable."""
        return [f for f in self.frontiers_left if f["status"] in ("abandoned", "reachable")]

    @property
    def exploration_complete(self) -> bool:
        """The mission's own verdict: it ended exploring with no frontier abandoned (every one left is
        unreachable with the vehicle's clearance)."""
        return self.explore_done_s is not None and not self.frontiers_abandoned


class Mission:
    """``step(t, position_m, yaw_rad, lost)`` once per physics step; commands go to ``autopilot``."""

    def __init__(self, stack: MissionStack, autopilot: Autopilot, config: MissionConfig, home_xyz_m: np.ndarray,
                 home_yaw_rad: float, on_event: Callable[..., None] | None = None) -> None:
        self.stack, self.ap, self.config = stack, autopilot, config
        self.home = np.array(home_xyz_m, dtype=np.float64)
        self.home[2] = config.takeoff_altitude_m
        self.home_yaw = home_yaw_rad
        self.selector = FrontierSelector(self.home[:2], home_yaw_rad, stack.settings.explore)
        self.phase = Phase.PREFLIGHT
        self.counters = MissionCounters()
        self._event = on_event or (lambda t, kind, **kw: None)
        self._goal: np.ndarray | None = None
        self._goal_t = 0.0
        self._next_replan = 0.0
        self._next_plan = 0.0
        self._spin_index = 0
        self._lost_since: float | None = None
        self._counted_loss = False
        self._loss_onsets: list[float] = []  # start times of recent losses (flaky tracking)
        self._flaky_hold: np.ndarray | None = None  # where the vehicle holds while the tracking is flaky
        self._tracked_since = 0.0
        self._near_only = 0
        self._looked_at: list[np.ndarray] = []  # frontier goals a closer look was flown for (or tried)
        self._route: np.ndarray | None = None  # sub-goals through known free space to the goal
        self._hold_until = -math.inf
        self._stops_this_goal = 0
        self._after_stop = False  # a reactive stop's hold is running or just ended
        self._turn_at: np.ndarray | None = None  # after a stop: turning in place here before moving on
        self._turn_until = 0.0
        self._sub = 0
        self.routes_failed = 0

    # ------------------------------------------------------------------ the step
    def step(self, t: float, position_m: np.ndarray | None, yaw_rad: float, lost: bool) -> None:
        c, ap = self.config, self.ap
        if self.phase == Phase.PREFLIGHT:
            if t >= 0.5:
                ap.arm()
                ap.takeoff(c.takeoff_altitude_m)  # §5.2.2: take off to 1 m
                self._set(t, Phase.TAKEOFF)
            return
        if self.phase in (Phase.LAND, Phase.DONE):
            if self.phase == Phase.LAND and not ap.state().armed:
                self._set(t, Phase.DONE)
            return
        if position_m is None:
            return
        if self._odometry_lost(t, lost, position_m, yaw_rad):
            return
        if self.phase == Phase.TAKEOFF and ap.at_target():
            if c.spin:
                self._set(t, Phase.SPIN)
                self._spin_index = 1
                ap.goto(self.home, self.home_yaw + math.pi / 2)  # §5.2.2: turn 360 deg in quarter turns
            else:
                self._start_explore(t)
        elif self.phase == Phase.SPIN and ap.at_target() and self._yaw_reached():
            self._spin_index += 1
            if self._spin_index > 4:
                self._start_explore(t)
            else:
                ap.goto(self.home, self.home_yaw + self._spin_index * math.pi / 2)
        elif self.phase == Phase.EXPLORE:
            self._explore(t, position_m, yaw_rad)
        elif self.phase == Phase.RETURN:
            if np.linalg.norm(position_m[:2] - self.home[:2]) < c.home_tolerance_m:
                ap.land()  # §5.2.2: land at the take-off point
                self._set(t, Phase.LAND)
            else:
                if t >= self._next_replan:
                    self._next_replan = t + c.replan_period_s
                    self.stack.update_map()
                    if not self._plan_route(position_m):
                        self._route = None
                if t >= self._next_plan:
                    self._drive(t, position_m)

    def _yaw_reached(self, tolerance_rad: float = math.radians(8.0)) -> bool:
        target = self.home_yaw + self._spin_index * math.pi / 2
        return abs(float(wrap_angle(self.ap.state().yaw_rad - target))) < tolerance_rad

    # ------------------------------------------------------------------ phases
    def _set(self, t: float, phase: Phase) -> None:
        log.info("t=%.1f mission phase: %s", t, phase.value)
        self.phase = phase
        self._event(t, "phase", phase=phase.value)

    def _start_explore(self, t: float) -> None:
        self.counters.explore_started_s = t
        self._next_replan = t
        self._set(t, Phase.EXPLORE)

    def _explore(self, t: float, position_m: np.ndarray, yaw_rad: float) -> None:
        c = self.config
        stop = self.stack.stop
        if t < self._hold_until:
            return
        if self._after_stop:  # the hold is over: plan first, the new target's first step decides
            self._after_stop = False
            stop.new_target()
            self._turn_at, self._turn_until = np.array(position_m, dtype=np.float64), t + c.turn_max_s
        elif stop.latched and (self._turn_at is not None or (
                stop.latched_by == "camera" and not self._heading_towards_view(position_m, yaw_rad))):
            stop.new_target()  # the obstacle is ahead of the camera but the vehicle is not moving towards it
        if stop.latched:  # §4.5 reactive stop: hold, then a new target (a fresh route from here)
            self.counters.reactive_stops += 1
            self._stops_this_goal += 1
            log.info("t=%.1f reactive stop %d: an obstacle in the corridor ahead; holding %.1f s", t,
                     self.counters.reactive_stops, c.stop_hold_s)
            self.ap.goto(position_m, yaw_rad)
            self.stack.set_motion_path(None)  # holding: not moving along a path
            self._event(t, "reactive_stop", position_m=[round(float(v), 3) for v in position_m],
                        corridor=stop.latched_by)
            self._hold_until = t + c.stop_hold_s
            self._after_stop = True
            if self._goal is not None and self._stops_this_goal >= c.stops_per_goal:
                self._give_up(t, "reactive stops")  # stopped again and again: try the others first
            self._next_replan = t + c.stop_hold_s
            return
        reached = self._reached(position_m)
        timed_out = self._goal is not None and t - self._goal_t > c.goal_timeout_s
        if timed_out:
            self.counters.goal_timeouts += 1
            self._give_up(t, "timeout")
        if t >= self._next_replan or reached or self._goal is None:
            self._next_replan = t + c.replan_period_s
            self.stack.update_map()
            if not reached and self._goal is not None and not self.stack.is_reachable(self._goal[:2], self._goal[2]):
                self._drop_unreachable(t)  # §4.5 again on the map seen on the way: the goal is in an obstacle
            if reached or self._goal is None:
                self._select(t, position_m)
                if self.phase != Phase.EXPLORE:
                    return
            elif not self._plan_route(position_m):
                self._give_up(t, "no route")
                return
        if self._goal is not None and t >= self._next_plan:
            self._drive(t, position_m)

    def _reached(self, position_m: np.ndarray) -> bool:
        """Within goal_reached_m of the goal, or of the route's end when the route ends farther from the goal:
        the route planner moved the goal to the nearest cell with the vehicle's clearance (a frontier cell by
        a wall or an obstacle), the nearest the vehicle may come; the route never leads beyond it."""
        if self._goal is None:
            return False
        r = self.config.goal_reached_m
        if np.linalg.norm(position_m[:2] - self._goal[:2]) < r:
            return True
        end = None if self._route is None or len(self._route) == 0 else self._route[-1]
        return end is not None and bool(np.linalg.norm(position_m[:2] - end) < r)

    def _heading_towards_view(self, position_m: np.ndarray, yaw_rad: float) -> bool:
        """Does the last waypoint lie ahead of the camera, within 45 deg of its axis (and > 2 cm ahead)? A
        stop latched while the vehicle holds, turns in place or moves sideways past a wall would otherwise
        re-trigger every second: the corridor it sees is not where it is going."""
        step = self.stack.last_vff
        if step is None:
            return True
        d = step.waypoint_m[:2] - position_m[:2]
        forward = float(d[0] * math.cos(yaw_rad) + d[1] * math.sin(yaw_rad))
        return forward > 0.02 and forward > math.cos(math.radians(45.0)) * float(np.hypot(d[0], d[1]))

    def _select(self, t: float, position_m: np.ndarray) -> None:
        fr = self.stack.detect_frontiers(position_m)
        if fr is None:
            return
        z = self.config.takeoff_altitude_m
        routes: list[RouteCheck] = []

        def route_check() -> RouteCheck:  # the open cells of the route's least clearance, built once
            if not routes:
                check = self.stack.route_check(position_m[:2])
                assert check is not None  # update_map ran before the selection: there is a grid
                routes.append(check)
            return routes[0]

        def has_route(goal_xy: np.ndarray) -> bool:
            return route_check().check(goal_xy)

        sel = self.selector.select(fr, position_m[:2], lambda g: self.stack.is_reachable(g, z),
                                   has_route if self.stack.grid is not None else None)
        if sel is None:
            if self.selector.outcome == Outcome.ONLY_NEAR_LAST_GOAL and self._near_only < 2:
                self._near_only += 1  # frontiers remain only next to the last goal: look again once more
                self.selector.last_goal_xy_m = None
                return
            def comes_near(cell_xy: np.ndarray) -> bool:  # a route ends within goal_reached_m of the cell
                return route_check().nearest_reached(cell_xy, self.config.goal_reached_m) is not None

            frontiers_left = self._frontiers_left(fr, comes_near if self.stack.grid is not None else None)
            if routes and self._closer_look(t, position_m, frontiers_left, routes[0]):
                return
            self.counters.explore_done_s = t
            self.counters.frontiers_left = frontiers_left
            abandoned = self.counters.frontiers_abandoned
            if abandoned:
                log.warning("t=%.1f exploration ended with %d frontier(s) abandoned: %s", t, len(abandoned),
                            "; ".join(f"({f['goal_xy'][0]:.2f}, {f['goal_xy'][1]:.2f}): {f['why']}" for f in abandoned))
            else:
                log.info("t=%.1f exploration complete: %s", t, self.selector.reason)
            self._event(t, "exploration_complete" if not abandoned else "exploration_ended",
                        reason=self.selector.reason, frontiers_left=self.counters.frontiers_left)
            self._goal = np.array(self.home)
            self._goal_t = t
            if not self._plan_route(position_m):
                self._route = None  # no known route home: the force field alone
            self._set(t, Phase.RETURN)
            return
        self._near_only = 0
        self._goal = np.array([sel.goal_xy_m[0], sel.goal_xy_m[1], z])
        self._goal_t = t
        self._stops_this_goal = 0
        if not self._plan_route(position_m):
            self._give_up(t, "no route")
            return
        outcome = self.selector.outcome
        assert outcome is not None  # set by every selection
        self.counters.goals.append({"t": round(t, 3), "goal_xy": [round(v, 3) for v in sel.goal_xy_m],
                                    "quadrant": sel.quadrant, "outcome": outcome.value,
                                    "reason": sel.reason})
        self._event(t, "goal", goal_xy=[round(v, 3) for v in sel.goal_xy_m], quadrant=sel.quadrant)

    def _closer_look(self, t: float, position_m: np.ndarray, frontiers_left: list[dict], routes: RouteCheck) -> bool:
        """Before exploration ends with a frontier left for want of a route with the minimum clearance (or
        with a route only to cells the selector did not try), fly once to the routable cell nearest its goal
        (within closer_look_m) and look: a door seen from afar maps narrower than it is, from in front of it
        as wide as it is (docs/planning.md "Doorways"). True when such a look was started."""
        c = self.config
        if c.closer_look_m <= 0:
            return False
        for f in frontiers_left:  # no route yet, or routable only to cells the selector did not try
            if not (f["status"] == "reachable" or f["why"].startswith("no route")):
                continue
            goal = np.asarray(f["goal_xy"], float)
            if self._looked_at_near(goal):
                continue
            self._looked_at.append(goal)
            spot = routes.nearest_reached(goal, c.closer_look_m)
            if spot is None or np.hypot(*(spot - position_m[:2])) < c.goal_reached_m:
                continue  # nowhere to look from, or already there
            self._goal = np.array([spot[0], spot[1], c.takeoff_altitude_m])
            self._goal_t = t
            self._stops_this_goal = 0
            if not self._plan_route(position_m):
                continue
            self._turn_at = None
            log.info("t=%.1f a closer look at the frontier at (%.2f, %.2f) (%s) from (%.2f, %.2f)", t, goal[0],
                     goal[1], f["why"], spot[0], spot[1])
            self._event(t, "closer_look", frontier_xy=[round(float(v), 3) for v in goal],
                        goal_xy=[round(float(v), 3) for v in spot])
            return True
        self._goal = None
        return False

    def _looked_at_near(self, goal_xy: np.ndarray) -> bool:
        """Was a closer look flown (or tried) for a frontier goal within unreachable_radius_m of this one?"""
        r = self.stack.settings.explore.unreachable_radius_m
        return any(float(np.hypot(*(goal_xy - g))) <= r for g in self._looked_at)

    def _frontiers_left(self, fr: object, has_route: Callable[[np.ndarray], bool] | None) -> list[dict]:
        """What each frontier still there at the end is: abandoned (failed max_attempts times, with the give-up
        reasons), unreachable (occupied voxels, §4.5, or no route with the minimum clearance to within
        goal_reached_m of any of its cells: ``has_route``) or reachable."""
        sel, out = self.selector, []
        z = self.config.takeoff_altitude_m
        r = self.stack.settings.explore.unreachable_radius_m
        c_min = self.stack.settings.planning.route.min_clearance_m
        for f in fr.frontiers:  # type: ignore[attr-defined]
            goal = sel.goal_of(f)
            if sel.is_chosen(f):
                continue
            entry = {"goal_xy": [round(goal[0], 3), round(goal[1], 3)], "size_m": round(f.size * f.resolution_m, 2)}
            failed = sel.attempts_failed(goal)
            if failed >= sel.config.max_attempts:
                why = [e["why"] for e in self.counters.failures
                       if math.hypot(e["goal_xy"][0] - goal[0], e["goal_xy"][1] - goal[1]) <= r]
                entry.update(status="abandoned", why=f"failed {failed} times: " + ", ".join(why))
            elif any(math.hypot(g[0] - goal[0], g[1] - goal[1]) <= r for g in sel.unreachable_goals) or \
                    not self.stack.is_reachable(np.asarray(goal), z):
                entry.update(status="unreachable", why="occupied voxels at the goal (§4.5 check)")
            elif has_route is not None and not any(has_route(p) for p in f.cells_xy_m()[::4]):
                entry.update(status="unreachable", why=f"no route with {c_min:.3g} m clearance")
            elif self._looked_at_near(np.asarray(goal)):
                # looked at from close by (_closer_look) and still with no route for the selector
                entry.update(status="unreachable", why=f"no route with {c_min:.3g} m "
                                                       "clearance after a closer look")
            else:
                entry.update(status="reachable", why="a route comes near some of its cells; none was chosen")
            out.append(entry)
        return out

    def _plan_route(self, position_m: np.ndarray) -> bool:
        """Sub-goals to the goal through known free space (``planning.route``); False when there is none."""
        if self.stack.grid is None or self._goal is None:
            return False
        route = self.stack.route(position_m[:2], self._goal[:2])
        if route is None:
            self.routes_failed += 1
            return False
        self._route, self._sub = route, 0
        return True

    def _target(self, position_m: np.ndarray) -> np.ndarray:
        """The route's next sub-goal (at flight altitude), or the goal itself."""
        if self._route is None or len(self._route) == 0:
            assert self._goal is not None  # driving: a goal is set
            return self._goal
        while self._sub < len(self._route) - 1 and np.linalg.norm(self._route[self._sub] - position_m[:2]) < 0.4:
            self._sub += 1
        xy = self._route[self._sub]
        return np.array([xy[0], xy[1], self.config.takeoff_altitude_m])

    def _drive(self, t: float, position_m: np.ndarray) -> None:
        """One VFF step towards the route's next sub-goal; the waypoint goes to the autopilot (§4.5)."""
        self._next_plan = t + 1.0 / self.config.planner_rate_hz
        if self._turn_at is not None and self._turn_first(t, position_m):
            return
        target = self._target(position_m)
        step = self.stack.plan(position_m, target)
        wp = step.waypoint_m.copy()
        wp[2] = self.config.takeoff_altitude_m
        self.ap.goto(wp, step.yaw_rad)
        self.stack.set_motion_path(self._motion_path(position_m, wp, target))
        self.counters.waypoints.append((t, *wp, step.yaw_rad, step.status.value))  # type: ignore[arg-type]  # wp: (3,)
        if step.status.value == "stuck" and self.phase == Phase.EXPLORE:
            self._give_up(t, "vff stuck")

    def _motion_path(self, position_m: np.ndarray, waypoint_m: np.ndarray, target_m: np.ndarray,
                     length_m: float = 2.0) -> np.ndarray:
        """(K, 3) the path about to be flown: from the vehicle through the waypoint, the route's sub-goal and
        the route beyond, cut at ``length_m`` (the reactive stop's corridor follows it)."""
        z = self.config.takeoff_altitude_m
        pts = [np.asarray(position_m[:2], float), waypoint_m[:2], target_m[:2]]
        if self._route is not None and len(self._route):
            pts += list(self._route[self._sub + 1:])
        out, total = [pts[0]], 0.0
        for p in pts[1:]:
            d = float(np.linalg.norm(p - out[-1]))
            if d < 1e-3:
                continue
            if total + d >= length_m:
                out.append(out[-1] + (p - out[-1]) * (length_m - total) / d)
                break
            out.append(np.asarray(p, float))
            total += d
        if len(out) < 2:
            out.append(out[0] + 1e-3)  # on the spot: a stub (the stop then looks only where the vehicle is)
        xy = np.asarray(out)
        return np.column_stack([xy, np.full(len(xy), z)])

    def _turn_first(self, t: float, position_m: np.ndarray) -> bool:
        """After a stop: turn in place towards the route's next sub-goal while it lies more than turn_first_deg
        off the vehicle's yaw (held there, it would see the obstacle that stopped it in its corridor again and
        again while moving off sideways). True while turning."""
        d = self._target(position_m)[:2] - position_m[:2]
        yaw = math.atan2(d[1], d[0])
        err = float(wrap_angle(yaw - self.ap.state().yaw_rad))
        if t >= self._turn_until or float(np.hypot(d[0], d[1])) < 1e-3 or abs(err) <= math.radians(
                self.config.turn_first_deg):
            self._turn_at = None
            return False
        assert self._turn_at is not None  # _drive turns only with a turn point
        self.ap.goto(self._turn_at, yaw)
        self.stack.set_motion_path(None)  # turning in place
        return True

    def _drop_unreachable(self, t: float) -> None:
        """The current goal failed the §4.5 occupied-voxel check on the current map: unreachable for good
        (like a refusal at selection), e.g. a goal by an obstacle the map had not seen when it was chosen."""
        assert self._goal is not None  # checked on the way to it
        goal = self._goal[:2]
        self.selector.mark_unreachable(goal)
        self.counters.unreachable_on_way += 1
        log.info("t=%.1f goal (%.2f, %.2f) unreachable on the updated map: another goal", t, goal[0], goal[1])
        self._event(t, "goal_unreachable", goal_xy=[round(float(v), 3) for v in goal])
        self._goal = None

    def _give_up(self, t: float, why: str) -> None:
        """Abandon the current goal: not a visit, so the selector defers it for a later retry."""
        if self._goal is None:
            return
        self.selector.mark_failed(self._goal[:2])
        self.counters.given_up += 1
        self.counters.failures.append({"t": round(t, 3), "goal_xy": [round(float(v), 3) for v in self._goal[:2]],
                                       "why": why})
        self._event(t, "goal_given_up", goal_xy=[round(float(v), 3) for v in self._goal[:2]], why=why)
        self._goal = None

    def _odometry_lost(self, t: float, lost: bool, position_m: np.ndarray, yaw_rad: float) -> bool:
        """§4.5: on a long odometry loss land where we are (dissertation) or hold and continue on recovery;
        a burst of short losses (flaky tracking) is one long loss. True while the mission is held."""
        c = self.config
        if not lost:
            if self._lost_since is not None:
                if t - self._lost_since > c.max_lost_s:
                    self.counters.recovered += 1
                    self._event(t, "odometry_recovered", lost_s=round(t - self._lost_since, 3))
                    if self._flaky_hold is None:
                        self._resume(t)
                self._tracked_since = t
            self._lost_since = None
            self._counted_loss = False
            return self._flaky(t, position_m)
        if self._lost_since is None:
            self._lost_since = t
            self._loss_onsets = [s for s in self._loss_onsets if t - s <= c.flaky_window_s] + [t]
            if self._flaky_hold is None and len(self._loss_onsets) >= c.flaky_losses:
                return self._start_flaky(t, position_m, yaw_rad)
            return self._flaky_hold is not None
        lost_s = t - self._lost_since
        if lost_s <= c.max_lost_s:
            return self._flaky_hold is not None
        if c.on_odometry_loss == "land" or lost_s > 3 * c.max_lost_s:
            if not self._counted_loss:
                self.counters.odometry_losses += 1
            self.counters.landed_on_loss += 1
            self._event(t, "odometry_lost_land", lost_s=round(lost_s, 3))
            self.ap.land()
            self._set(t, Phase.LAND)
            return True
        if not self._counted_loss:
            self.counters.odometry_losses += 1
            self._counted_loss = True
            self._event(t, "odometry_lost_hold", lost_s=round(lost_s, 3))
        self.ap.goto(position_m, yaw_rad)  # hold while the odometry re-initialises
        return True

    def _start_flaky(self, t: float, position_m: np.ndarray, yaw_rad: float) -> bool:
        """flaky_losses losses within flaky_window_s: held (or landed) as one long loss."""
        c = self.config
        self.counters.odometry_losses += 1
        self.counters.flaky_holds += 1
        self._counted_loss = True  # this loss is the burst's: not counted again if it grows long
        self._event(t, "odometry_flaky", losses=len(self._loss_onsets), window_s=c.flaky_window_s)
        log.warning("t=%.1f odometry flaky: %d losses within %.1f s; %s", t, len(self._loss_onsets),
                    c.flaky_window_s, "landing" if c.on_odometry_loss == "land" else "holding")
        if c.on_odometry_loss == "land":
            self.counters.landed_on_loss += 1
            self.ap.land()
            self._set(t, Phase.LAND)
            return True
        if self.phase == Phase.EXPLORE:
            self._give_up(t, "odometry flaky")  # the way there lost the tracking: try the others first
        self._route = None
        self._flaky_hold = np.array(position_m, dtype=np.float64)
        self.ap.goto(self._flaky_hold, yaw_rad)
        return True

    def _flaky(self, t: float, position_m: np.ndarray) -> bool:
        """While held for flaky tracking: True until the odometry has tracked flaky_steady_s in a row."""
        if self._flaky_hold is None:
            return False
        if t - self._tracked_since < self.config.flaky_steady_s:
            return True
        self._flaky_hold = None
        self._loss_onsets = []
        self.counters.recovered += 1
        self._event(t, "odometry_steady", position_m=[round(float(v), 3) for v in position_m])
        self._resume(t)
        return False

    def _resume(self, t: float) -> None:
        """After a hold: the phase's own command again (a take-off or a spin step would wait forever)."""
        if self.phase == Phase.TAKEOFF:
            self.ap.goto(self.home, self.home_yaw)
        elif self.phase == Phase.SPIN:
            self.ap.goto(self.home, self.home_yaw + self._spin_index * math.pi / 2)
        else:
            self._next_replan = t  # explore / return: a fresh route from here

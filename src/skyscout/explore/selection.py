"""Goal selection among frontiers (dissertation §4.4): the three criteria.

(a) Quadrants. The plane around the take-off point ``home_xy_m`` is cut into four quadrants relative to
    the take-off heading ``home_yaw_rad`` (ENU yaw, counter-clockwise from +x), numbered in the order
    they are visited, clockwise seen from above (clockwise = decreasing ENU angle):

        quadrant 0: ahead,  relative bearing in (-45, 45] deg  (the one the vehicle faces at take-off)
        quadrant 1: right,  (-135, -45] deg
        quadrant 2: behind, (135, 180] or [-180, -135] deg
        quadrant 3: left,   (45, 135] deg

    Exploration starts in quadrant 0 and stays in the current quadrant while it has an eligible
    frontier; only when it has none does it move on clockwise (0 -> 1 -> 2 -> 3 -> 0 ...). An empty
    quadrant is passed over in the same call, so the effective start is the first quadrant, clockwise
    from the one faced at take-off, that contains frontiers. A frontier belongs to the quadrant of its
    goal point.
(b) At most once. The centroids of chosen frontiers are remembered; a frontier whose centroid lies within
    ``chosen_radius_m`` of one of them counts as chosen and is never chosen again. When frontiers carry
    their cells (``Frontier.resolution_m`` > 0), it must also share ``chosen_overlap`` of its cells with
    that chosen frontier: the same frontier, still unobserved, rather than a new one that the vehicle's
    view has pushed less than ``chosen_radius_m`` further.
(c) Nearest. In the current quadrant the frontier whose goal point is nearest the last goal sent (the
    current position before the first goal) is chosen, provided it is at least ``min_goal_distance_m``
    from that goal; nearer ones are not eligible in this call.

Reachability: the caller may pass ``is_reachable(goal_xy) -> bool`` (the local planner's occupied-voxel
check, §4.5). It is asked lazily, nearest candidate first; a goal it refuses is marked unreachable, and
every frontier whose goal lies within ``unreachable_radius_m`` of a marked goal is skipped from then on.

Routes (our addition): the caller may also pass ``has_route(goal_xy) -> bool`` (is there a route through
known free space from the vehicle, ``planning.route.RouteCheck``). A goal with no route is replaced by
another cell of its frontier that has one; a frontier none of whose cells has a route is passed over in
this call but not marked unreachable (the map may open one later).

Failed attempts (our addition): a goal the vehicle did not reach (``mark_failed``: timeout, repeated
reactive stops, no route, VFF stuck) is not a visit, so its frontier is not counted as chosen; it is only
deferred. Frontiers near a failed goal are candidates again once no fresh frontier is left in any quadrant,
nearest first, until ``max_attempts`` attempts near that place have failed. A retry goes to the frontier's
cell nearest the failed goal that has no failed attempt near it, if there is one (``_fresh_cell``). Only the
occupied-voxel check (``is_reachable``, §4.5) marks a goal unreachable for good.

Exploration is complete (``Outcome.COMPLETE``) when no quadrant holds an unchosen, not-unreachable
frontier and no failed one has attempts left. If the only such frontiers are within
``min_goal_distance_m`` of the last goal, ``select`` returns None with ``Outcome.ONLY_NEAR_LAST_GOAL`` (not
complete: the caller may rescan or stop).
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from skyscout.errors import InputError
from skyscout.explore.config import ExploreConfig
from skyscout.explore.frontiers import Frontier, FrontierResult, _check_position

__all__ = ["FrontierSelector", "Outcome", "Selection", "quadrant_of"]

log = logging.getLogger(__name__)

_QUARTER = math.pi / 2


class Outcome(str, enum.Enum):
    """Why the last ``select`` call returned what it did."""

    SELECTED = "selected"
    COMPLETE = "complete"  # no unchosen, reachable frontier in any quadrant
    ONLY_NEAR_LAST_GOAL = "only_near_last_goal"  # the only ones left are < min_goal_distance_m from it


def quadrant_of(xy_m: Any, home_xy_m: Any, home_yaw_rad: float = 0.0) -> np.ndarray:
    """(N, 2) world x, y -> (N,) int quadrant 0..3 (0 ahead, 1 right, 2 behind, 3 left; see module doc).

    The take-off point itself (zero offset) is in quadrant 0.
    """
    xy = np.atleast_2d(np.asarray(xy_m, dtype=np.float64))
    home = np.asarray(home_xy_m, dtype=np.float64).reshape(-1)[:2]
    bearing = np.arctan2(xy[:, 1] - home[1], xy[:, 0] - home[0]) - home_yaw_rad
    # clockwise angle from the start of quadrant 0 (bearing +45 deg), in [0, 2 pi)
    cw = np.mod(math.pi / 4 - bearing, 2 * math.pi)
    # bearing exactly +45 deg belongs to quadrant 0 (intervals closed on the counter-clockwise side)
    q = np.floor(cw / _QUARTER + 1e-12).astype(np.int64)
    q = np.where(np.isclose(cw, 2 * math.pi), 0, q)
    return np.clip(q, 0, 3)  # type: ignore[no-any-return]


@dataclass(frozen=True, eq=False)
class Selection:
    """The chosen frontier and the goal point to send (world x, y metres)."""

    frontier: Frontier
    goal_xy_m: tuple[float, float]
    quadrant: int
    distance_from_last_goal_m: float
    reason: str


class FrontierSelector:
    """Chooses the next exploration goal among frontiers by the three criteria of §4.4 (module doc).

    State: ``quadrant`` (current, starts at 0), ``chosen_centroids`` (criterion b), ``unreachable_goals``,
    ``last_goal_xy_m``, ``history`` of selections, and ``outcome`` / ``reason`` of the last call.
    """

    def __init__(self, home_xy_m: Any, home_yaw_rad: float = 0.0, config: ExploreConfig | None = None) -> None:
        self.config = config or ExploreConfig()
        self.home_xy_m = _check_position(home_xy_m, "home_xy_m")
        if not math.isfinite(float(home_yaw_rad)):
            raise InputError(f"home_yaw_rad must be finite, got {home_yaw_rad!r}")
        self.home_yaw_rad = float(home_yaw_rad)
        self.quadrant = 0
        self.chosen_centroids: list[tuple[float, float]] = []
        self._chosen_cells: list[cKDTree | None] = []  # beside chosen_centroids: the chosen frontier's cells
        self.unreachable_goals: list[tuple[float, float]] = []
        self.failed_goals: list[tuple[float, float]] = []  # one entry per failed attempt
        self.last_goal_xy_m: tuple[float, float] | None = None
        self.history: list[Selection] = []
        self.outcome: Outcome | None = None
        self.reason = ""

    @property
    def complete(self) -> bool:
        """True once a ``select`` call found no unchosen reachable frontier anywhere."""
        return self.outcome is Outcome.COMPLETE

    def goal_of(self, frontier: Frontier) -> tuple[float, float]:
        """The goal point sent for ``frontier`` (``config.goal_point``)."""
        return frontier.centroid_cell_xy_m if self.config.goal_point == "centroid_cell" else frontier.nearest_xy_m

    def mark_unreachable(self, goal_xy_m: Any) -> None:
        """Remember a goal the planner cannot reach (frontiers with a goal near it are skipped)."""
        xy = _check_position(goal_xy_m, "goal_xy_m")
        self.unreachable_goals.append((float(xy[0]), float(xy[1])))

    def mark_failed(self, goal_xy_m: Any) -> None:
        """The vehicle gave up on this goal without reaching it: its frontier is not counted as chosen (the
        selection's centroid is forgotten) and is deferred until no fresh frontier is left (module doc)."""
        xy = _check_position(goal_xy_m, "goal_xy_m")
        goal = (float(xy[0]), float(xy[1]))
        self.failed_goals.append(goal)
        for sel in reversed(self.history):
            if math.hypot(sel.goal_xy_m[0] - goal[0], sel.goal_xy_m[1] - goal[1]) < 1e-6:
                c = sel.frontier.centroid_xy_m
                if c in self.chosen_centroids:
                    k = self.chosen_centroids.index(c)
                    del self.chosen_centroids[k], self._chosen_cells[k]
                break

    def attempts_failed(self, goal_xy_m: tuple[float, float]) -> int:
        """Failed attempts within ``unreachable_radius_m`` of ``goal_xy_m``."""
        r = self.config.unreachable_radius_m
        return sum(1 for g in self.failed_goals if math.hypot(g[0] - goal_xy_m[0], g[1] - goal_xy_m[1]) <= r)

    def is_chosen(self, frontier: Frontier) -> bool:
        """Criterion (b): the frontier's centroid is within ``chosen_radius_m`` of a chosen centroid (and,
        with cells on both sides, ``chosen_overlap`` of its cells lie within one cell of that one's)."""
        cfg = self.config
        if not self.chosen_centroids:
            return False
        c = np.asarray(self.chosen_centroids)
        cx, cy = frontier.centroid_xy_m
        near = np.hypot(c[:, 0] - cx, c[:, 1] - cy) <= cfg.chosen_radius_m
        for k in np.flatnonzero(near):
            tree = self._chosen_cells[k]
            if cfg.chosen_overlap <= 0 or tree is None or not frontier.resolution_m > 0:
                return True
            one_cell = 1.01 * math.sqrt(2) * frontier.resolution_m  # the 8 neighbours
            d, _ = tree.query(frontier.cells_xy_m(), distance_upper_bound=one_cell)
            if np.isfinite(d).mean() >= cfg.chosen_overlap:
                return True
        return False

    def _reachable_goal(self, frontier: Frontier, goal: tuple[float, float],
                        is_reachable: Callable[[np.ndarray], bool],
                        has_route: Callable[[np.ndarray], bool] | None = None,
                        ) -> tuple[tuple[float, float] | None, bool]:
        """(``goal`` if reachable, else the frontier cell nearest to it that is (cells ``alternative_spacing_m``
        apart, at most ``alternative_goals`` asked), else None; whether any asked cell passed ``is_reachable``).
        Reachable = ``is_reachable`` and, when given, ``has_route``. A doorway's centroid cell often lies next
        to its frame: the frontier is still reachable through its middle."""
        passed = False

        def ok(p: np.ndarray) -> bool:
            nonlocal passed
            if not bool(is_reachable(p)):
                return False
            passed = True
            return has_route is None or bool(has_route(p))

        if ok(np.array(goal)):
            return goal, True
        # a fallback cell that failed as often as a goal may is not offered again
        for p in self._alternative_cells(frontier, goal, self.config.max_attempts, away_from_goal=True):
            if ok(p):
                log.debug("frontier goal (%.2f, %.2f) unreachable: its cell (%.2f, %.2f) is used", *goal, *p)
                return (float(p[0]), float(p[1])), True
        # a long frontier seen through a doorway: the cells near the goal may all lie beyond the door, while
        # its cell nearest the vehicle (at the door) has a route
        near = np.asarray(frontier.nearest_xy_m, dtype=np.float64)
        if (passed and has_route is not None and self.config.alternative_goals > 0 and frontier.resolution_m > 0
                and self.attempts_failed((float(near[0]), float(near[1]))) < self.config.max_attempts
                and ok(near)):
            log.debug("frontier goal (%.2f, %.2f) unreachable: its cell nearest the vehicle is used", *goal)
            return (float(near[0]), float(near[1])), True
        return None, passed

    def _fresh_cell(self, frontier: Frontier, goal: tuple[float, float],
                    is_reachable: Callable[[np.ndarray], bool] | None,
                    has_route: Callable[[np.ndarray], bool] | None) -> tuple[float, float] | None:
        """For a retry: the frontier cell nearest ``goal`` with no failed attempt near it (farther than
        ``unreachable_radius_m`` from every failed goal) that passes the checks, or None. A goal that failed
        (e.g. three reactive stops in front of the same obstacle) would likely fail the same way again."""
        for p in self._alternative_cells(frontier, goal, 1, away_from_goal=False):
            if (is_reachable is None or is_reachable(p)) and (has_route is None or has_route(p)):
                return float(p[0]), float(p[1])
        return None

    def _alternative_cells(self, frontier: Frontier, goal: tuple[float, float], max_failed: int,
                           away_from_goal: bool) -> Iterator[np.ndarray]:
        """(2,) cells of ``frontier`` to ask instead of ``goal``, nearest first: ``alternative_spacing_m``
        apart (and from ``goal`` when ``away_from_goal``), with fewer than ``max_failed`` failed attempts
        near them; at most ``alternative_goals``, none for hand-made frontiers without cells."""
        cfg = self.config
        if cfg.alternative_goals == 0 or not frontier.resolution_m > 0:
            return
        xy = frontier.cells_xy_m()
        order = np.argsort(np.hypot(xy[:, 0] - goal[0], xy[:, 1] - goal[1]), kind="stable")
        asked: list[np.ndarray] = []
        for i in order:
            p = xy[i]
            if away_from_goal and np.hypot(p[0] - goal[0], p[1] - goal[1]) < cfg.alternative_spacing_m:
                continue
            if any(np.hypot(*(p - q)) < cfg.alternative_spacing_m for q in asked):
                continue
            if self.attempts_failed((float(p[0]), float(p[1]))) >= max_failed:
                continue
            asked.append(p)
            yield p.copy()
            if len(asked) >= cfg.alternative_goals:
                return

    def _remember(self, frontier: Frontier) -> None:
        self.chosen_centroids.append(frontier.centroid_xy_m)
        self._chosen_cells.append(cKDTree(frontier.cells_xy_m()) if frontier.resolution_m > 0 else None)

    def select(
        self,
        frontiers: FrontierResult | Iterable[Frontier],
        position_xy_m: Any,
        is_reachable: Callable[[np.ndarray], bool] | None = None,
        has_route: Callable[[np.ndarray], bool] | None = None,
    ) -> Selection | None:
        """The next goal, or None (see ``outcome`` / ``reason``: complete, or only near ones left)."""
        cfg = self.config
        position = _check_position(position_xy_m)
        items = list(frontiers.frontiers if isinstance(frontiers, FrontierResult) else frontiers)
        for f in items:
            if not isinstance(f, Frontier):
                raise InputError(f"frontiers must be Frontier records, got {type(f).__name__}")
        ref = np.asarray(self.last_goal_xy_m if self.last_goal_xy_m is not None else position)
        n_chosen = n_unreachable = n_exhausted = 0
        candidates: list[tuple[int, float, int, Frontier, tuple[float, float]]] = []
        deferred: list[tuple[int, float, int, Frontier, tuple[float, float]]] = []
        for i, f in enumerate(items):
            goal = self.goal_of(f)
            if self.is_chosen(f):
                n_chosen += 1
            elif _near(goal, self.unreachable_goals, cfg.unreachable_radius_m):
                n_unreachable += 1
            else:
                q = int(quadrant_of(goal, self.home_xy_m, self.home_yaw_rad)[0])
                item = (q, float(np.hypot(goal[0] - ref[0], goal[1] - ref[1])), i, f, goal)
                failed = self.attempts_failed(goal)
                if failed == 0:
                    candidates.append(item)
                elif failed < cfg.max_attempts:
                    deferred.append(item)
                else:
                    n_exhausted += 1
        checks = (is_reachable, has_route)
        sel, n_unreachable = self._pick(candidates, checks, len(items), n_chosen, n_unreachable, retry=False)
        if sel is None and self.outcome is Outcome.COMPLETE and deferred:
            sel, _ = self._pick(deferred, checks, len(items), n_chosen, n_unreachable, retry=True)
        if sel is None:
            self.reason += f", {n_exhausted} failed {cfg.max_attempts} times"
            log.info("frontier selection: %s (%s)", self.outcome.value, self.reason)  # type: ignore[union-attr]
        return sel

    def _pick(
        self,
        candidates: list[tuple[int, float, int, Frontier, tuple[float, float]]],
        checks: tuple[Callable[[np.ndarray], bool] | None, Callable[[np.ndarray], bool] | None],
        n_items: int,
        n_chosen: int,
        n_unreachable: int,
        retry: bool,
    ) -> tuple[Selection | None, int]:
        """Criteria (a) and (c) over ``candidates``; sets ``outcome`` / ``reason``. Returns the selection and
        ``n_unreachable`` plus the goals the reachability check refused here."""
        cfg = self.config
        is_reachable, has_route = checks
        if is_reachable is None and has_route is not None:
            is_reachable = _every_goal  # only the route check is asked for
        n_near = n_no_route = 0
        passed: list[int] = []
        for k in range(4):
            q = (self.quadrant + k) % 4
            in_q = sorted((c for c in candidates if c[0] == q), key=lambda c: (c[1], c[2]))
            eligible = [c for c in in_q if c[1] >= cfg.min_goal_distance_m]
            n_near += len(in_q) - len(eligible)
            for _, dist, _, f, goal in eligible:
                dist_goal = goal
                fresh = self._fresh_cell(f, goal, is_reachable, has_route) if retry else None
                if fresh is not None:
                    log.debug("retry of (%.2f, %.2f) from another cell (%.2f, %.2f)", *goal, *fresh)
                    goal = fresh
                elif is_reachable is not None:
                    reachable, any_passed = self._reachable_goal(f, goal, is_reachable, has_route)
                    if reachable is None and any_passed:  # reachable but no route now: not marked
                        n_no_route += 1
                        log.debug("frontier goal (%.2f, %.2f): no route to any of its cells now", *goal)
                        continue
                    if reachable is None:
                        self.unreachable_goals.append(goal)
                        n_unreachable += 1
                        log.debug("frontier goal (%.2f, %.2f) unreachable: marked", *goal)
                        continue
                    goal = reachable
                if q != self.quadrant:
                    log.info("exploration moves clockwise to quadrant %d (passed over %s)", q, passed)
                self.quadrant = q
                self._remember(f)
                self.last_goal_xy_m = goal
                self.outcome = Outcome.SELECTED
                again = (f"retry after {self.attempts_failed(dist_goal)} failed attempt(s)"
                         f"{' from another cell' if fresh is not None else ''}: " if retry else "")
                self.reason = (f"{again}quadrant {q}: nearest eligible frontier to the last goal ({dist:.2f} m, "
                               f"size {f.size}); passed over quadrants {passed}; skipped {n_chosen} chosen, "
                               f"{n_unreachable} unreachable, {n_no_route} without a route, {n_near} nearer "
                               f"than {cfg.min_goal_distance_m} m")
                sel = Selection(f, goal, q, dist, self.reason)
                self.history.append(sel)
                return sel, n_unreachable
            passed.append(q)
        self.outcome = Outcome.ONLY_NEAR_LAST_GOAL if n_near else Outcome.COMPLETE
        self.reason = (f"no eligible frontier in any quadrant: {n_items} frontiers, {n_chosen} chosen, "
                       f"{n_unreachable} unreachable, {n_no_route} without a route, {n_near} nearer than "
                       f"{cfg.min_goal_distance_m} m to the last goal")
        return None, n_unreachable


def _every_goal(goal_xy_m: np.ndarray) -> bool:
    return True


def _near(xy: tuple[float, float], points: list[tuple[float, float]], radius_m: float) -> bool:
    if not points:
        return False
    p = np.asarray(points)
    return bool(np.any(np.hypot(p[:, 0] - xy[0], p[:, 1] - xy[1]) <= radius_m))

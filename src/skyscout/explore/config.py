"""Configuration of frontier exploration (dissertation §4.4): WFD frontier detection and goal selection."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from skyscout.configbase import ConfigBlock


class ExploreConfig(ConfigBlock):
    """Frontier detection (Wavefront Frontier Detector) and the three selection criteria of §4.4."""

    # --- detection (skyscout.explore.frontiers)
    # "wfd": the Keidar & Kaminka two-level BFS, JIT-compiled with Numba (pure Python without Numba);
    # "vectorised": scipy.ndimage labelling, same frontiers by construction (tests compare both)
    method: Literal["wfd", "vectorised"] = "wfd"
    # neighbourhood of the free-space wavefront and of the grouping of frontier cells into frontiers.
    # 4 (default) does not leak through one-cell diagonal walls of a projected map; the frontier-cell
    # test itself always looks at the 8 neighbours (a FREE cell with an UNKNOWN 8-neighbour)
    connectivity: Literal[4, 8] = 4
    # frontiers with size * resolution below this are dropped (0 keeps every frontier)
    min_frontier_size_m: float = Field(0.2, ge=0.0)
    # robot cell not FREE (e.g. unknown under the vehicle at take-off): start the wavefront from the
    # nearest FREE cell within this radius; 0 = refuse (InputError)
    start_search_radius_m: float = Field(0.3, ge=0.0)

    # --- selection (skyscout.explore.selection)
    # the goal point sent for a frontier: the frontier cell nearest its centroid (the centroid itself may
    # lie in unknown or occupied space for a curved frontier) or the frontier cell nearest the robot
    goal_point: Literal["centroid_cell", "nearest_cell"] = "centroid_cell"
    # criterion (c): the chosen goal is the one nearest the last goal sent, at least this far from it
    min_goal_distance_m: float = Field(1.0, ge=0.0)
    # criterion (b): a frontier whose centroid lies within this radius of an already chosen frontier's
    # centroid counts as chosen
    chosen_radius_m: float = Field(1.0, ge=0.0)
    # ... and, when the frontiers carry their cells, shares at least this fraction of its cells (within one
    # cell) with that chosen frontier: it is the same frontier, still unobserved. A frontier the vehicle has
    # looked at is made of new cells even when its centroid moved less than chosen_radius_m (an arc seen from
    # its middle); 0 = the centroid distance alone
    chosen_overlap: float = Field(0.5, ge=0.0, le=1.0)
    # a frontier whose goal point lies within this radius of a goal reported unreachable is skipped
    unreachable_radius_m: float = Field(0.5, ge=0.0)
    # a goal point the reachability check refuses: other cells of the same frontier, this far apart and
    # nearest first, are asked (up to alternative_goals) before the frontier is given up (0 = never)
    alternative_goals: int = Field(8, ge=0)
    alternative_spacing_m: float = Field(0.25, gt=0.0)
    # a goal the vehicle failed to reach (timeout, repeated reactive stops, no route, VFF stuck) is not
    # evidence that the frontier is unreachable: it does not count as chosen and is tried again, after every
    # fresh frontier, up to this many attempts in all (1 = never again, the dissertation's rule)
    max_attempts: int = Field(3, ge=1)

"""Configuration of local planning and safety (dissertation §4.5): goal reachability, the 3-D virtual force
field (eqs. 12-15) with its local-minimum escape, and the reactive stop on the depth image.

Distances in metres, world ENU; the reactive-stop corridor is in the camera optical frame (x right, y down,
z forward). Vehicle size: the simulated Iris-like quadrotor has 0.275 m arms (550 mm motor to motor,
``sim.vehicle.arm_length_m``); with the propeller discs its footprint radius is ~0.35-0.4 m diagonally and
~0.31 m across the body y axis, hence the defaults below. docs/planning.md explains every formula.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from skyscout.configbase import ConfigBlock as _Block


class ReachabilityConfig(_Block):
    """§4.5: a goal with more than ``max_occupied`` occupied voxels within ``radius_m`` is unreachable."""

    radius_m: float = Field(0.35, gt=0.0, le=5.0)  # ~ the vehicle radius: the vehicle must fit at the goal
    # more occupied voxel centres than this within the radius -> unreachable; > 0 tolerates a few stray
    # (noise) voxels of the OctoMap
    max_occupied: int = Field(2, ge=0)


class VffConfig(_Block):
    """The 3-D virtual force field (§4.5, eqs. 12-15) and its stall detection / escape."""

    # --- forces ---
    attractive_gain: float = Field(1.0, gt=0.0)  # k_a, eq. 12 (unit-less: the force has magnitude k_a)
    repulsive_gain: float = Field(1.5, gt=0.0)  # k_r, eq. 15 (> k_a: repulsion wins at safety_radius_m)
    influence_radius_m: float = Field(1.0, gt=0.0, le=10.0)  # R, eq. 13: voxels farther exert no force
    safety_radius_m: float = Field(0.5, gt=0.0)  # r_s, eq. 14: the nearest-voxel term is 1 here
    vehicle_radius_m: float = Field(0.35, gt=0.0)  # the body's radius (r_v, docs/planning.md "Doorways")
    # hard limit: a waypoint never comes closer to a voxel centre than this: the reactive stop's path corridor
    # (planning.stop.half_width_path_m, 0.40). At r_v the VFF pushed its waypoint 0.35-0.40 m from a wall
    # (repelled by a table top on the other side) and the stop fired on the path it was given. 0.425 (the
    # corridor plus half a voxel) explored fewer 1.0 m doors (3 / 5 against 5 / 5; docs/planning.md)
    waypoint_clearance_m: float = Field(0.40, gt=0.0)
    # 2.5-D (§4.4): 0 keeps the forces horizontal (the vehicle holds its height), 1 = full 3-D
    vertical_weight: float = Field(1.0, ge=0.0, le=1.0)
    # repulsion is scaled by min(1, |g - p| / goal_relief_m) so goals near walls stay reachable
    # (the "goal non-reachable with obstacles nearby" problem of potential fields); 0 = off (dissertation)
    goal_relief_m: float = Field(0.0, ge=0.0)

    # --- waypoint ---
    # waypoint distance from the current position: at 10 Hz the autopilot's position loop (gain 1) flies
    # ~0.5 m/s towards it, the cruise speed of the mission (docs/mission.md)
    step_m: float = Field(0.5, gt=0.0, le=5.0)
    # ... and in open space, where no mapped voxel lies within influence_radius_m (no repulsion): a longer
    # step, so the vehicle cruises faster there and slows to step_m near obstacles (= step_m: one speed)
    open_step_m: float = Field(0.75, gt=0.0, le=5.0)
    min_step_m: float = Field(0.02, gt=0.0)  # the hard limit halves the step down to this, then holds
    goal_tolerance_m: float = Field(0.1, gt=0.0)  # |g - p| below this: goal reached
    yaw: Literal["motion", "goal"] = "motion"  # yaw along the step or towards the goal

    # --- local minima (stall detection, escape) ---
    stall_window: int = Field(10, ge=2, le=1000)  # steps over which progress is measured
    # stall: the distance to the goal fell by less than this fraction of the path length flown over the
    # window (0.1: less than 10 % of the motion went towards the goal), or the resultant force is ~0
    stall_progress_ratio: float = Field(0.1, ge=0.0, lt=1.0)
    stall_force: float = Field(0.05, ge=0.0)  # |F| / k_a below this is a stall at once (equilibrium)
    escape: Literal["wall_follow", "none"] = "wall_follow"
    # turning side of the wall following: "auto" = the side the goal lies on, ties (symmetric traps) to
    # the side with fewer voxels, then to the left; "left"/"right" = always that side
    escape_side: Literal["auto", "left", "right"] = "auto"
    follow_distance_m: float = Field(0.6, gt=0.0)  # distance to the wall held while following it
    follow_gain: float = Field(2.0, ge=0.0)  # radial correction per metre of distance error
    # leave the wall when the goal is closer than at the stall by this much and the way to it is clear
    leave_margin_m: float = Field(0.1, ge=0.0)
    max_escape_steps: int = Field(400, ge=1)  # give up (status "stuck") after this many escape steps

    @model_validator(mode="after")
    def _ordered(self) -> VffConfig:
        if not self.vehicle_radius_m < self.safety_radius_m < self.influence_radius_m:
            raise ValueError("need vehicle_radius_m < safety_radius_m < influence_radius_m, got "
                             f"{self.vehicle_radius_m}, {self.safety_radius_m}, {self.influence_radius_m}")
        if not self.vehicle_radius_m <= self.waypoint_clearance_m < self.safety_radius_m:
            raise ValueError("need vehicle_radius_m <= waypoint_clearance_m < safety_radius_m, got "
                             f"{self.vehicle_radius_m}, {self.waypoint_clearance_m}, {self.safety_radius_m}")
        if not self.vehicle_radius_m < self.follow_distance_m < self.influence_radius_m:
            raise ValueError("need vehicle_radius_m < follow_distance_m < influence_radius_m")
        if self.min_step_m > self.step_m:
            raise ValueError(f"min_step_m ({self.min_step_m}) must be <= step_m ({self.step_m})")
        return self


class ReactiveStopConfig(_Block):
    """§4.5 reactive stop: depth points inside a corridor ahead (camera optical frame) stop the vehicle."""

    half_width_m: float = Field(0.45, gt=0.0)  # |x| < this: ~0.31 m half body width + 0.14 m margin
    half_height_m: float = Field(0.25, gt=0.0)  # |y| < this: the vehicle is ~0.2 m tall, + margin
    stop_distance_m: float = Field(0.6, gt=0.0)  # a corridor point with z < this stops the vehicle
    min_range_m: float = Field(0.1, ge=0.0)  # depth below this is invalid (0 = invalid pixel anyway)
    max_range_m: float = Field(4.0, gt=0.0)  # corridor points up to here give closest_m (for reports)
    pixel_stride: int = Field(4, ge=1, le=64)  # every n-th row and column
    min_points: int = Field(5, ge=1)  # corridor points needed to stop (single-pixel noise does not)
    # "path": the corridor follows the planned path (the route the vehicle is about to fly, given by the
    # mission), half_width_path_m each side of it, so a doorway the route leads through is not an obstacle;
    # "camera": the dissertation's corridor along the optical axis, half_width_m each side (docs/planning.md)
    corridor: Literal["path", "camera"] = "path"
    # the vehicle radius (planning.vff.vehicle_radius_m 0.35) + 0.05 m: below what routes keep on the planner's
    # grid (route.min_clearance_m 0.45 with route.grid_erosion_m 0.05: route cell centres >= 0.45 m from
    # occupied cell centres, >= 0.425 m from their edges), so a wall the route keeps clear of is never inside it
    half_width_path_m: float = Field(0.40, gt=0.0)

    @model_validator(mode="after")
    def _ordered(self) -> ReactiveStopConfig:
        if not self.min_range_m < self.stop_distance_m <= self.max_range_m:
            raise ValueError("need min_range_m < stop_distance_m <= max_range_m")
        return self


class RouteConfig(_Block):
    """Routes through known free space on the planner's 2-D grid (``planning.route``), the sub-goals the VFF
    flies towards (docs/planning.md "Doorways")."""

    clearance_m: float = Field(0.55, gt=0.0)  # preferred clearance of routes (> the stop corridor)
    # the least clearance a route may keep (a doorway): more than this to every obstacle, a gap passing when
    # wider than twice it, 0.9 m (vff.vehicle_radius_m 0.35 + 0.10 m): on the true geometry 1.0 m doors pass,
    # 0.9 m ones do not. A frontier with no such route is first looked at from the nearest routable cell
    # (mission.closer_look_m), then reported unreachable
    min_clearance_m: float = Field(0.45, gt=0.0)
    # the planner's grid narrows a gap by about a cell (depth noise and pose error spill jamb points into its
    # edge cells: tests/test_projected_grid.py); routes on it give that back (a mapped 1.0 m door is 18-19 cells,
    # a 0.9 m one 16-17; an 18-cell gap passes, a 17-cell one does not)
    grid_erosion_m: float = Field(0.05, ge=0.0)
    # a route cell with less than clearance_m costs this many steps: routes keep the preferred clearance
    # except where the map has no room (one door on the way no longer brings the whole route to the minimum)
    narrow_cost: int = Field(4, ge=1)

    @model_validator(mode="after")
    def _ordered(self) -> RouteConfig:
        if self.min_clearance_m > self.clearance_m:
            raise ValueError(f"need min_clearance_m <= clearance_m, got {self.min_clearance_m}, {self.clearance_m}")
        return self


class PlanningConfig(_Block):
    """Local planning and safety (§4.5)."""

    reachability: ReachabilityConfig = ReachabilityConfig()
    vff: VffConfig = VffConfig()
    stop: ReactiveStopConfig = ReactiveStopConfig()
    route: RouteConfig = RouteConfig()

    @model_validator(mode="after")
    def _agree(self) -> PlanningConfig:
        # the VFF must not step where the reactive stop would stop it (docs/planning.md "Doorways")
        if self.vff.waypoint_clearance_m < self.stop.half_width_path_m:
            raise ValueError(f"vff.waypoint_clearance_m ({self.vff.waypoint_clearance_m}) must be >= "
                             f"stop.half_width_path_m ({self.stop.half_width_path_m})")
        if self.route.min_clearance_m <= self.vff.vehicle_radius_m:  # a route must leave room for the body
            raise ValueError(f"route.min_clearance_m ({self.route.min_clearance_m}) must be > "
                             f"vff.vehicle_radius_m ({self.vff.vehicle_radius_m})")
        return self

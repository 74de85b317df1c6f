"""The sensor rig: where each sensor sits on the vehicle (``rig.*``), for the simulator and a real vehicle alike.

Positions are in the body frame (FLU: x forward, y left, z up) from the body origin, the centre of gravity
(docs/design.md "Frames"). The camera looks forward (its optical z along body x, optical x to body -y,
optical y to body -z); the rangefinder looks down (body -z); the IMU's axes are the body's.
"""

from __future__ import annotations

import numpy as np

from skyscout.configbase import ConfigBlock as _Block
from skyscout.geometry import R_BODY_OPTICAL, make_T


class MountConfig(_Block):
    """One sensor's position on the body, metres, body FLU."""

    position_m: tuple[float, float, float]


class RigConfig(_Block):
    """The vehicle's sensor mounts. On a real vehicle, measure them; the simulator builds its vehicle from them."""

    camera: MountConfig = MountConfig(position_m=(0.10, 0.0, 0.0))  # §5.2: 10 cm ahead of the CoG
    rangefinder: MountConfig = MountConfig(position_m=(0.0, 0.0, -0.05))  # under the body, looking down
    # at the body origin: the estimators take its rates and specific force as the body's (no lever arm)
    imu: MountConfig = MountConfig(position_m=(0.0, 0.0, 0.0))


def T_body_camera(rig: RigConfig) -> np.ndarray:
    """(4, 4) pose of the camera optical frame (x right, y down, z forward) in the body FLU frame."""
    return make_T(R_BODY_OPTICAL, np.asarray(rig.camera.position_m, dtype=np.float64))

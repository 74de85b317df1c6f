"""ArduPilot parameters for GPS-free flight on skyscout's external navigation (``skyscout autopilot-setup``).

Pure: the parameter set follows from the MAVLink message chosen and the camera mount offset. Values are
from the ArduPilot Copter documentation ("Non-GPS navigation", "EKF source selection"); PX4's equivalents
(EKF2_EV_CTRL, EKF2_HGT_REF, EKF2_EV_DELAY, EKF2_EV_POS_X/Y/Z) are documented in docs/hardware.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from skyscout.autopilot.mavlink_frames import vector_flu_to_frd

#: EK3_SRCn_* source values (ArduPilot EKF3)
SRC_NONE, SRC_BARO, SRC_RANGEFINDER, SRC_EXTERNAL_NAV = 0, 1, 2, 6
_POSZ = {"external_nav": SRC_EXTERNAL_NAV, "rangefinder": SRC_RANGEFINDER, "baro": SRC_BARO}


@dataclass(frozen=True)
class Parameter:
    """One ArduPilot parameter: its name, the value skyscout needs, why, and whether it needs a reboot."""

    name: str
    value: float
    reason: str
    reboot: bool = False
    aliases: tuple[str, ...] = ()  # older firmware's names for it (tried in turn when ``name`` is unknown)


def ardupilot_parameters(message: Literal["ODOMETRY", "VISION_POSITION_ESTIMATE"],
                         sensor_offset_flu_m: tuple[float, float, float],
                         position_source_z: Literal["baro", "rangefinder", "external_nav"] = "baro",
                         ) -> list[Parameter]:
    """The parameters for EKF3 on external navigation without GPS.

    ``sensor_offset_flu_m`` is where the sent pose refers to (the camera) in the body FLU frame, metres;
    ArduPilot wants it in FRD (VISO_POS_X/Y/Z) to remove the lever arm itself. ``position_source_z`` is the
    EKF's height reference: the barometer by default because it survives the loss of the poses (camera, SLAM
    or the whole companion computer); with the poses as the only height source a vision loss during LAND
    left ArduPilot's EKF without height and the vehicle climbed away (docs/hardware.md).
    """
    if message not in ("ODOMETRY", "VISION_POSITION_ESTIMATE"):
        raise ValueError(f"unknown external-navigation message {message!r}")
    if position_source_z not in _POSZ:
        raise ValueError(f"unknown height source {position_source_z!r} (known: {', '.join(_POSZ)})")
    off = vector_flu_to_frd(sensor_offset_flu_m) + 0.0  # + 0.0: no -0.0 in the printout
    velxy = SRC_EXTERNAL_NAV if message == "ODOMETRY" else SRC_NONE
    return [
        Parameter("VISO_TYPE", 1, "visual odometry over MAVLink", reboot=True),
        Parameter("VISO_POS_X", round(float(off[0]), 4), "camera ahead of the CoG (FRD, m)"),
        Parameter("VISO_POS_Y", round(float(off[1]), 4), "camera right of the CoG (FRD, m)"),
        Parameter("VISO_POS_Z", round(float(off[2]), 4), "camera below the CoG (FRD, m)"),
        Parameter("AHRS_EKF_TYPE", 3, "EKF3"),
        Parameter("EK3_ENABLE", 1, "EKF3 on", reboot=True),
        Parameter("EK2_ENABLE", 0, "EKF2 off", reboot=True),
        Parameter("EK3_SRC1_POSXY", SRC_EXTERNAL_NAV, "horizontal position from external navigation"),
        Parameter("EK3_SRC1_VELXY", velxy,
                  "horizontal velocity from ODOMETRY" if velxy else "VISION_POSITION_ESTIMATE has no velocity"),
        Parameter("EK3_SRC1_POSZ", _POSZ[position_source_z], _POSZ_REASON[position_source_z]),
        Parameter("EK3_SRC1_VELZ", velxy, "vertical velocity as the horizontal"),
        Parameter("EK3_SRC1_YAW", SRC_EXTERNAL_NAV, "yaw from external navigation (no compass indoors)"),
        Parameter("COMPASS_USE", 0, "no compass indoors (external-nav yaw)"),
        Parameter("GPS1_TYPE", 0, "no GPS", reboot=True, aliases=("GPS_TYPE",)),  # GPS_TYPE before 4.6
        Parameter("FS_EKF_ACTION", 1, "EKF failsafe (vision lost): LAND"),
        Parameter("ARMING_CHECK", 1, "all pre-arm checks (skyscout waits for them, never skips them)"),
    ]


_POSZ_REASON = {
    "baro": "height from the barometer: survives a vision loss (skyscout corrects its targets for baro drift)",
    "rangefinder": "height from the flight controller's own rangefinder (RNGFND1_*): survives a vision loss",
    "external_nav": "height from the poses alone: UNSAFE, a vision loss leaves the EKF without height",
}


def parameter_table(params: list[Parameter], current: dict[str, float | None] | None = None) -> list[dict]:
    """Rows for printing/JSON: name, wanted value, current value (None: unknown), change needed, reboot."""
    rows = []
    for p in params:
        cur = None if current is None else current.get(p.name)
        rows.append({"name": p.name, "value": p.value, "current": cur,
                     "change": cur is None or abs(float(cur) - p.value) > 1e-6,
                     "reboot": p.reboot, "reason": p.reason})
    return rows

"""``skyscout autopilot-setup``: read (and with ``apply``, write and verify) the ArduPilot parameters for
GPS-free flight on skyscout's external navigation (the parameter set itself is ``params.ardupilot_parameters``)."""

from __future__ import annotations

import logging
from typing import Any

from skyscout.autopilot.config import MavlinkConfig
from skyscout.autopilot.params import ardupilot_parameters, parameter_table
from skyscout.errors import AutopilotError

log = logging.getLogger(__name__)


def run_autopilot_setup(config: MavlinkConfig, apply: bool = False,
                        camera_position_m: tuple[float, float, float] = (0.10, 0.0, 0.0)) -> dict[str, Any]:
    """Connect, compare each parameter with the vehicle's value, optionally PARAM_SET the differing ones;
    ``camera_position_m`` is the camera mount (``rig.camera``, body FLU) that VISO_POS_X/Y/Z describe."""
    from skyscout.autopilot.mavlink import MavlinkAutopilot

    wanted = ardupilot_parameters(config.message, camera_position_m, config.position_source_z)
    current: dict[str, float | None] = {}
    changed: list[str] = []
    on_vehicle: dict[str, str] = {}  # our name -> the firmware's (GPS1_TYPE is GPS_TYPE before ArduPilot 4.6)
    with MavlinkAutopilot(config) as ap:
        for p in wanted:
            current[p.name] = None
            for name in (p.name, *p.aliases):
                try:
                    current[p.name] = ap.get_param(name)
                    on_vehicle[p.name] = name
                    break
                except AutopilotError as exc:
                    last = exc
            if current[p.name] is None:
                log.warning("%s", last)
        before = dict(current)
        warnings = _height_source_warnings(config, ap)
        if apply:
            for row in parameter_table(wanted, current):
                if not row["change"]:
                    continue
                if current[row["name"]] is None:
                    raise AutopilotError(f"parameter {row['name']} is not on this vehicle: set it by hand (see "
                                         "docs/hardware.md) or update the firmware")
                current[row["name"]] = ap.set_param(on_vehicle[row["name"]], row["value"])
                changed.append(row["name"])
                log.info("set %s = %s", row["name"], row["value"])
    rows = parameter_table(wanted, current)
    for r in rows:
        r["previous"] = before.get(r["name"])
        r["name_on_vehicle"] = on_vehicle.get(r["name"])
    reboot = any(p.reboot and p.name in changed for p in wanted)
    if reboot:
        log.warning("reboot the flight controller: %s take effect only after a reboot",
                    ", ".join(p.name for p in wanted if p.reboot and p.name in changed))
    return {"connection": config.connection, "message": config.message, "parameters": rows, "applied": apply,
            "changed": changed, "reboot_required": reboot, "warnings": warnings,
            "px4": "EKF2_EV_CTRL=15, EKF2_HGT_REF=3 (vision), EKF2_EV_DELAY=<camera latency ms>, "
                   "EKF2_EV_POS_X/Y/Z=VISO_POS_X/Y/Z (docs/hardware.md)"}


def _height_source_warnings(config: MavlinkConfig, ap: Any) -> list[str]:
    """Refuse a rangefinder height without a rangefinder; warn about vision as the only height source."""
    if config.position_source_z == "rangefinder":
        try:
            kind = ap.get_param("RNGFND1_TYPE")
        except AutopilotError:
            kind = None
        if not kind:
            raise AutopilotError("hardware.mavlink.position_source_z=rangefinder (EK3_SRC1_POSZ=2) needs a downward "
                                 "rangefinder on the flight controller: set RNGFND1_TYPE, RNGFND1_ORIENT=25 and "
                                 "RNGFND1_MAX_CM first, or keep the default baro")
        return []
    if config.position_source_z == "external_nav":
        text = ("EK3_SRC1_POSZ=6: the poses are the EKF's only height source; when they stop (camera, SLAM or "
                "companion lost) ArduPilot has no height reference (on SITL the vehicle climbed past 1,000 m "
                "during LAND). Use the default baro unless you know why not")
        log.warning("%s", text)
        return [text]
    return []

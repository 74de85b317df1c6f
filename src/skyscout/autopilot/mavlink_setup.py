"""``skyscout autopilot-setup``: read (and with ``apply``, write and verify) the ArduPilot parameters for
GPS-free flight on skyscout's external navigation (the parameter set itself is ``params.ardupilot_parameters``)."""

from __future__ import annotations

import logging
from typing import Any

from skyscout.autopilot.params import ardupilot_parameters, parameter_table
from skyscout.errors import AutopilotError
from skyscout.hardware_config import MavlinkConfig

log = logging.getLogger(__name__)


def run_autopilot_setup(config: MavlinkConfig, apply: bool = False) -> dict[str, Any]:
    """Connect, compare each parameter with the vehicle's value, optionally PARAM_SET the differing ones."""
    from skyscout.autopilot.mavlink import MavlinkAutopilot

    wanted = ardupilot_parameters(config.message, config.sensor_offset_m, config.position_source_z)
    current: dict[str, float | None] = {}
    changed: list[str] = []
    with MavlinkAutopilot(config) as ap:
        for p in wanted:
            try:
                current[p.name] = ap.get_param(p.name)
            except AutopilotError as exc:
                log.warning("%s", exc)
                current[p.name] = None
        before = dict(current)
        if apply:
            for row in parameter_table(wanted, current):
                if not row["change"]:
                    continue
                if current[row["name"]] is None:
                    raise AutopilotError(f"parameter {row['name']} is not on this vehicle: set it by hand (see "
                                         "docs/hardware.md) or update the firmware")
                current[row["name"]] = ap.set_param(row["name"], row["value"])
                changed.append(row["name"])
                log.info("set %s = %s", row["name"], row["value"])
    rows = parameter_table(wanted, current)
    for r in rows:
        r["previous"] = before.get(r["name"])
    reboot = any(p.reboot and p.name in changed for p in wanted)
    if reboot:
        log.warning("reboot the flight controller: %s take effect only after a reboot",
                    ", ".join(p.name for p in wanted if p.reboot and p.name in changed))
    return {"connection": config.connection, "message": config.message, "parameters": rows, "applied": apply,
            "changed": changed, "reboot_required": reboot,
            "px4": "EKF2_EV_CTRL=15, EKF2_HGT_REF=3 (vision), EKF2_EV_DELAY=<camera latency ms>, "
                   "EKF2_EV_POS_X/Y/Z=VISO_POS_X/Y/Z (docs/hardware.md)"}

"""Autopilots: the Autopilot Protocol and an explicit registry of implementations."""

from __future__ import annotations

from collections.abc import Callable

from skyscout.autopilot.base import Autopilot, AutopilotEvent, AutopilotState, FlightMode
from skyscout.errors import ConfigError


def _sim_factory(**kwargs) -> Autopilot:
    from skyscout.autopilot.sim import SimAutopilot

    return SimAutopilot(**kwargs)


def _mavlink_factory(**kwargs) -> Autopilot:
    from skyscout.autopilot.mavlink import MavlinkAutopilot

    return MavlinkAutopilot(**kwargs)  # config=settings.hardware.mavlink


#: name -> factory; a new autopilot is one file plus one line here
AUTOPILOTS: dict[str, Callable[..., Autopilot]] = {"sim": _sim_factory, "mavlink": _mavlink_factory}


def create_autopilot(name: str, **kwargs) -> Autopilot:
    """Instantiate a registered autopilot by name."""
    try:
        factory = AUTOPILOTS[name]
    except KeyError:
        raise ConfigError(f"unknown autopilot '{name}' (known: {', '.join(sorted(AUTOPILOTS))})") from None
    return factory(**kwargs)


__all__ = ["AUTOPILOTS", "Autopilot", "AutopilotEvent", "AutopilotState", "FlightMode", "create_autopilot"]

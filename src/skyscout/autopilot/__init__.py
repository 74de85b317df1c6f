"""Autopilots: the Autopilot Protocol (base.py); the implementations are sim.py and mavlink.py."""

from __future__ import annotations

from skyscout.autopilot.base import Autopilot, AutopilotEvent, AutopilotState, FlightMode

__all__ = ["Autopilot", "AutopilotEvent", "AutopilotState", "FlightMode"]

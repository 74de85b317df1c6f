"""Configuration of the hardware path (issue 7): MAVLink link, live sensors, replay topics."""

from __future__ import annotations

from skyscout.configbase import ConfigBlock as _Block


class HardwareConfig(_Block):
    """The hardware path's settings (``hardware.*``)."""

"""The one exception family of skyscout.

Every failure a user can cause (bad input, bad configuration, a missing file) is a ``SkyscoutError``;
the CLI turns it into a one-line message and exit code 2.
"""


class SkyscoutError(Exception):
    """Base of every error skyscout raises on purpose."""


class ConfigError(SkyscoutError):
    """A configuration key is unknown or a value is out of range."""


class SceneError(SkyscoutError):
    """A scene name is unknown or a scene file is malformed."""


class InputError(SkyscoutError):
    """Malformed user input (waypoints, paths, files)."""


class SimulationError(SkyscoutError):
    """The simulator cannot run as configured (rates, rendering back end)."""


class AutopilotError(SkyscoutError):
    """The autopilot refused a command or could not be reached."""

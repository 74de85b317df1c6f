"""What every command shares: the option types, settings loading and output. Imports nothing of the CLI."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Optional

import typer

if TYPE_CHECKING:
    from skyscout.config import Settings

__all__ = ["ConfigOpt", "JsonOpt", "SeedOpt", "SetOpt", "configure_logging", "emit", "settings_from"]

ConfigOpt = Annotated[Optional[Path], typer.Option("--config", help="YAML profile to load.")]
SetOpt = Annotated[Optional[list[str]], typer.Option("--set", help="Dotted override, e.g. sim.camera.rate_hz=15.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]
SeedOpt = Annotated[Optional[int], typer.Option("--seed", help="Random seed (default: run.seed).")]


def configure_logging(verbose: bool) -> None:
    """Log records to stderr (stdout carries the command's result)."""
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    logging.getLogger("OpenGL").setLevel(logging.WARNING)  # PyOpenGL's "No OpenGL_accelerate" on every run


def settings_from(config: Path | None, overrides: list[str] | None, seed: int | None) -> Settings:
    """Settings from a profile, dotted overrides and ``--seed`` (which sets ``run.seed``)."""
    from skyscout.config import load_settings

    extra = list(overrides or [])
    if seed is not None:
        extra.append(f"run.seed={seed}")
    return load_settings(config, extra)


def resolve_input(text: str) -> str:
    """An input path (``PATH``, ``replay:PATH``, ``realsense:PATH``) with its symbolic links resolved, before the
    command makes its own run folder: ``runs/latest`` moves then, and would name the new, empty folder."""
    prefix = next((p for p in ("replay:", "realsense:") if text.startswith(p)), "")
    path = Path(text[len(prefix):]).expanduser()
    if (not prefix and text.startswith("sim:")) or not path.exists():
        return text  # not a path, or a missing one: the command's own error names it as given
    return prefix + str(path.resolve())


def emit(result: dict[str, Any], as_json: bool) -> None:
    """One JSON object, or ``key: value`` lines with their colons aligned, on stdout."""
    if as_json:
        from skyscout.runs import json_safe

        typer.echo(json.dumps(json_safe(result), allow_nan=False))  # strict JSON: NaN and inf as null
    else:
        width = max((len(k) for k in result), default=0)
        for key, value in result.items():
            typer.echo(f"{key:>{width}}: {value}")

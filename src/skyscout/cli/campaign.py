"""``skyscout campaign``: an experiment matrix in parallel, resumable, with its report."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from skyscout.cli.options import emit, settings_from


def campaign(
    spec: Annotated[Path | None, typer.Argument(help="Campaign spec YAML (see docs/campaign.md).")] = None,
    preset: Annotated[str | None, typer.Option("--preset", help="A built-in spec: 'dissertation'.")] = None,
    workers: Annotated[int | None, typer.Option("--workers", min=1, max=512,
                                                   help="Local worker processes (default: the cores).")] = None,
    scheduler: Annotated[str | None, typer.Option("--scheduler",
                                                     help="Dask scheduler address, e.g. tcp://host:8786.")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="Output folder (default: runs/campaign-NAME); "
                                                "the same folder again resumes.")] = None,
    retry_failed: Annotated[bool, typer.Option("--retry-failed", help="Run failed runs again too.")] = False,
    set_: Annotated[list[str] | None, typer.Option("--set", help="Dotted override for every experiment, "
                                                   "e.g. sim.camera.rate_hz=15.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the aggregated numbers as one JSON object.")]
    = False,
) -> None:
    """The dissertation's experiment matrix (or a spec's sweep) in parallel; resumable; report.html/md."""
    from skyscout.campaign.runner import run_campaign
    from skyscout.campaign.spec import load_spec, with_overrides
    from skyscout.campaign.spec import preset as builtin
    from skyscout.errors import InputError

    if (spec is None) == (preset is None):
        raise InputError("give a spec file or --preset dissertation (one of them)")
    if preset:
        campaign_spec = builtin(preset)
    else:
        assert spec is not None  # one of the two, checked above
        campaign_spec = load_spec(spec)
    if set_:
        settings_from(None, set_, None)  # a bad key or value: ConfigError naming it, before anything runs
        campaign_spec = with_overrides(campaign_spec, set_)
    folder = out or Path("runs") / f"campaign-{campaign_spec.name}"
    try:
        summary = run_campaign(campaign_spec, folder, workers=workers, scheduler=scheduler,
                               retry_failed=retry_failed)
    except KeyboardInterrupt:
        typer.echo(f"aborted: the finished runs are kept in {folder}; the same command resumes", err=True)
        sys.exit(130)  # not typer.Exit: skyscout.cli.main drops the code typer returns in non-standalone mode
    if as_json:
        typer.echo(json.dumps(summary))
    else:
        from skyscout.campaign.report import tables

        for title, head, rows, _ in tables(summary["tables"]):
            typer.echo(f"\n{title}")
            typer.echo("  " + " | ".join(head))
            for r in rows:
                typer.echo("  " + " | ".join(r))
        typer.echo("")
        emit({k: v for k, v in summary.items() if k != "tables"}, False)
    if summary["runs"]["failed"]:
        sys.exit(1)  # some run failed (see the report); sys.exit for the reason above

"""Experiment campaigns: the dissertation's experiment matrix, or a user's sweep, run in parallel
on a local process pool or a Dask cluster, resumable, with an aggregated report. See docs/campaign.md."""

from skyscout.campaign.runner import expand, run_campaign
from skyscout.campaign.spec import CampaignSpec, Experiment, load_spec, parse_spec, preset

__all__ = ["CampaignSpec", "Experiment", "expand", "load_spec", "parse_spec", "preset", "run_campaign"]

"""Reports: figures and tables written into run folders (matplotlib, Agg back end)."""

from __future__ import annotations

from typing import Any


def lookup(d: Any, *keys: str) -> Any:
    """``d[k0][k1]...`` of nested metrics dicts; None as soon as a level is missing or not a dict."""
    for k in keys:
        if not isinstance(d, dict):
            return None
        d = d.get(k)
    return d

"""Campaign progress: a rich live bar on a terminal, one plain log line per finished run otherwise.

Both show runs done / failed / left, the elapsed time and an estimate of the time left (elapsed per run
finished in this invocation times the runs left; runs skipped because they were already done do not count).
"""

from __future__ import annotations

import logging
import sys
import time
from typing import Any

log = logging.getLogger(__name__)


def _hms(seconds: float | None) -> str:
    if seconds is None:
        return "?"
    s = round(seconds)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class CampaignProgress:
    """Counts finished runs; ``tty=None`` decides by whether stderr is a terminal."""

    def __init__(self, to_run: int, already_done: int, tty: bool | None = None) -> None:
        self.to_run, self.already_done = to_run, already_done
        self.done = self.failed = 0
        self._t0 = time.perf_counter()
        self._tty = sys.stderr.isatty() if tty is None else tty
        self._bar: Any = None
        log.info("campaign: %d runs to do, %d already done", to_run, already_done)
        if self._tty and to_run:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._bar = Progress(TextColumn("campaign"), BarColumn(), MofNCompleteColumn(),
                                 TextColumn("{task.description}"), TextColumn("elapsed"), TimeElapsedColumn(),
                                 transient=False)
            self._task = self._bar.add_task(self._text(live=True), total=to_run)
            self._bar.start()

    @property
    def left(self) -> int:
        return self.to_run - self.done - self.failed

    @property
    def elapsed_s(self) -> float:
        return time.perf_counter() - self._t0

    def estimate_s(self) -> float | None:
        """Seconds left at this invocation's pace so far; ``None`` before the first run finished."""
        finished = self.done + self.failed
        return None if finished == 0 else self.elapsed_s / finished * self.left

    def _text(self, live: bool = False) -> str:
        """The counts; ``live``: for the bar, whose own column shows the elapsed time as it runs."""
        elapsed = "" if live else f"  elapsed {_hms(self.elapsed_s)}"
        return f"done {self.done}  failed {self.failed}  left {self.left}{elapsed}  estimate {_hms(self.estimate_s())}"

    def finished(self, result: dict[str, Any]) -> None:
        """Count one finished run (``status`` ok or failed)."""
        if result.get("status") == "ok":
            self.done += 1
        else:
            self.failed += 1
        if self._bar is not None:
            self._bar.update(self._task, completed=self.done + self.failed, description=self._text(live=True))
            if result.get("status") != "ok":
                self._bar.console.log(f"failed: {result.get('run_id')}: {result.get('error')}")
        else:
            log.info("run %s %s in %.1f s (%s)%s", result.get("run_id"), result.get("status"),
                     result.get("wall_s") or 0.0, self._text(),
                     "" if result.get("status") == "ok" else f": {result.get('error')}")

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
        log.info("campaign: %s", self._text())

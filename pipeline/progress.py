"""Progress of long stages: rich progress bars on a terminal, plain log lines otherwise.

:class:`Progress` is the factory :func:`pipeline.run.run` takes:
``progress(label, total_plots)`` returns ``advance(n_plots)``.  Use it as a
context manager so a terminal display is closed on errors and Ctrl-C too::

    with terminal_progress() as prog:
        workflow.run_job(path, log=prog.log, progress=prog)

On a terminal each stage gets a bar (plots done / total, elapsed, remaining);
log messages are printed above the bars.  Otherwise (a scheduler, a pipe, a
log file) a stage writes a line at most every ``interval_s`` seconds and one
when it is done, e.g. ``iteration 1: alignment: 48% (9,744/20,387 plots, 5 s)``.
"""
from __future__ import annotations

import sys
import time
from typing import Callable, TextIO


class Progress:
    """Progress factory; ``interactive`` None means: bars when ``stream`` is a TTY."""

    def __init__(self, stream: TextIO | None = None, *, interactive: bool | None = None,
                 interval_s: float = 10.0, clock: Callable[[], float] = time.monotonic):
        self.stream = stream if stream is not None else sys.stderr
        if interactive is None:
            isatty = getattr(self.stream, "isatty", None)
            interactive = bool(isatty and isatty())
        self.interactive = interactive
        self.interval_s = interval_s
        self.clock = clock
        self._bars = None          # rich.progress.Progress while a display is live

    # -- context management
    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._bars is not None:
            bars, self._bars = self._bars, None
            bars.stop()

    def _start_bars(self):
        from rich.console import Console
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress as RichProgress, TextColumn,
                                   TimeElapsedColumn, TimeRemainingColumn)
        console = Console(file=self.stream, force_terminal=True)
        self._bars = RichProgress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                  TextColumn("{task.fields[unit]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                                  console=console, redirect_stdout=False, redirect_stderr=False)
        self._bars.start()
        return self._bars

    # -- output
    def log(self, message: str) -> None:
        """A log line; above the bars when they are shown."""
        if self._bars is not None:
            self._bars.console.print(message, markup=False, highlight=False, soft_wrap=True)
        else:
            self.stream.write(message + "\n")
            self.stream.flush()

    def __call__(self, label: str, total: int, unit: str = "plots") -> Callable[[int], None]:
        """``advance(n)`` of a stage of ``total`` ``unit``s (plots, or e.g. days of a backfill)."""
        total = max(int(total), 0)
        if self.interactive:
            bars = self._bars or self._start_bars()
            task = bars.add_task(label, total=total or None, unit=unit)
            return lambda n: bars.advance(task, n)
        return _PlainStage(self, label, total, unit)


class _PlainStage:
    """``advance(n)`` of one stage in plain mode: a line every interval and at the end."""

    def __init__(self, owner: Progress, label: str, total: int, unit: str = "plots"):
        self.owner, self.label, self.total, self.unit = owner, label, total, unit
        self.done = 0
        self.started = self.last = owner.clock()
        self.finished = False

    def __call__(self, n: int) -> None:
        if self.finished:
            return
        self.done += int(n)
        now = self.owner.clock()
        elapsed = now - self.started
        if self.total and self.done >= self.total:
            self.finished = True
            self.owner.log(f"{self.label}: done ({self.total:,} {self.unit}, {elapsed:.1f} s)")
        elif now - self.last >= self.owner.interval_s:
            self.last = now
            pct = f"{100.0 * self.done / self.total:.0f}% " if self.total else ""
            of = f"/{self.total:,}" if self.total else ""
            self.owner.log(f"{self.label}: {pct}({self.done:,}{of} {self.unit}, {elapsed:.0f} s)")


def terminal_progress(stream: TextIO | None = None) -> Progress:
    """Bars when stderr (or ``stream``) is a terminal, plain lines otherwise."""
    return Progress(stream)

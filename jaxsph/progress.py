"""A one-line text progress bar with ETA for long simulation runs.

On a terminal the bar is redrawn in place with ``\\r``; on other streams (CI logs, files) a new
line is printed at most every 10 % of progress so logs stay short.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable


def _format_duration(seconds: float) -> str:
    s = round(seconds)
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


def _format_value(value: int | float) -> str:
    return str(value) if isinstance(value, int) else f"{value:.4g}"


class ProgressBar:
    """Text progress bar ``label [#####.....] 45% 123/270 steps  t=0.45  ETA 12 s  k=v``.

    Args:
        total: Number of steps of the whole run.
        initial: Steps already done when the bar starts (a resumed run); the ETA is estimated
            from the steps done since.
        label: Text shown before the bar.
        stream: Output stream; defaults to ``sys.stderr``.
        enabled: If False nothing is written.
        width: Number of characters of the bar itself.
        clock: Function returning wall time in seconds (injectable for tests).
    """

    def __init__(
        self,
        total: int,
        *,
        initial: int = 0,
        label: str = "",
        stream: object | None = None,
        enabled: bool = True,
        width: int = 30,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.total = total
        self.initial = initial
        self.label = label
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled
        self.width = width
        self.clock = clock
        self.start = clock()
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty and isatty())
        self._last_len = 0
        self._last_decile = -1

    def update(self, done: int, **info: int | float) -> None:
        """Redraw the bar after ``done`` steps.

        Args:
            done: Steps completed so far.
            **info: Extra values shown as ``k=v``; ``t`` (simulation time) comes before the ETA.
        """
        if not self.enabled:
            return
        frac = min(max(done / self.total, 0.0), 1.0) if self.total > 0 else 1.0
        elapsed = self.clock() - self.start
        done_here = done - self.initial
        remaining = max(self.total - done, 0)
        eta = _format_duration(elapsed * remaining / done_here) if done_here > 0 else "--"
        filled = round(frac * self.width)
        parts = [
            f"{self.label} [{'#' * filled}{'.' * (self.width - filled)}] "
            f"{frac:4.0%} {done}/{self.total} steps".lstrip()
        ]
        if "t" in info:
            parts.append(f"t={_format_value(info.pop('t'))}")
        parts.append(f"ETA {eta}")
        parts += [f"{k}={_format_value(v)}" for k, v in info.items()]
        line = "  ".join(parts)
        if self.tty:
            self.stream.write("\r" + line.ljust(self._last_len))
            self._last_len = len(line)
        else:
            decile = int(frac * 10)
            if decile <= self._last_decile:
                return
            self._last_decile = decile
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        """End the bar line and print the total elapsed time."""
        if not self.enabled:
            return
        if self.tty and self._last_len:
            self.stream.write("\n")
        done_in = f"done in {_format_duration(self.clock() - self.start)}"
        self.stream.write(f"{self.label} {done_in}\n".lstrip())
        self.stream.flush()

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

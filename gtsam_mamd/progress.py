"""Progress of a long loop on stderr: a bar on a terminal, a plain line every N steps otherwise.

Piped or redirected output (``gtsam-mamd agent ... 2> agent.log``, a CI log) gets no carriage
returns or escape codes, only lines like ``synth_agent1: frame 100/300 (33%), 12 keyframes, 0 lost,
4.1 frames/s``, each flushed as it is written.
"""

from __future__ import annotations

import sys
import time
from typing import Optional, TextIO

from tqdm import tqdm

#: Frames between two plain progress lines when stderr is not a terminal.
PLAIN_EVERY = 50


class Progress:
    """Frames processed out of ``total``, with short ``key=value`` details.

    Args:
        total: number of steps.
        desc: what is processed (the sequence's name).
        stream: where to write (default: ``sys.stderr``).
        every: steps between plain lines (when ``stream`` is not a terminal).
        tty: force the bar (True) or plain lines (False); default: ``stream.isatty()``.
    """

    def __init__(self, total: int, desc: str, stream: Optional[TextIO] = None, every: int = PLAIN_EVERY,
                 tty: Optional[bool] = None):
        self.stream = sys.stderr if stream is None else stream
        self.total, self.desc, self.every = int(total), desc, max(1, int(every))
        self.done = 0
        self.details: dict[str, object] = {}
        self._t0 = time.perf_counter()
        isatty = getattr(self.stream, "isatty", lambda: False)
        self._bar = tqdm(total=self.total, desc=desc, unit="frame", file=self.stream, dynamic_ncols=True) \
            if (isatty() if tty is None else tty) else None

    def update(self, **details: object) -> None:
        """One more step done; ``details`` (e.g. ``keyframes=12``) are shown with it."""
        self.done += 1
        self.details = details
        if self._bar is not None:
            self._bar.set_postfix(details, refresh=False)
            self._bar.update(1)
        elif self.done % self.every == 0 or self.done == self.total:
            self._line()

    def _line(self) -> None:
        elapsed = time.perf_counter() - self._t0
        pct = f" ({100 * self.done // self.total}%)" if self.total else ""
        extra = "".join(f", {v} {k}" for k, v in self.details.items())
        rate = f", {self.done / elapsed:.1f} frames/s" if elapsed > 0 else ""
        print(f"{self.desc}: frame {self.done}/{self.total}{pct}{extra}{rate}", file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()

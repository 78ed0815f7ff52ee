"""A fit's progress on the console: one line per fit, never one per epoch.

On a terminal the line is rewritten in place (a carriage return) after every epoch:
epochs done of the total, the last loss and the time left. Anywhere else (a pipe, a
file, a Slurm log) a carriage return would leave every state behind, so the fit writes
one line when it ends, and on a long fit one at each tenth of its epochs at most every
:data:`LOG_EVERY_S` seconds. At DEBUG (``locbench -v``) every epoch is a line of its
own, as before; above INFO (``-q``) nothing is shown.
"""

from __future__ import annotations

import logging
import sys
import time
from typing import TextIO

LOG_EVERY_S = 30.0  # off a terminal: the shortest gap between two lines of one fit


class FitProgress:
    """The progress of one :func:`~.train.train` call.

    Args:
        name: the learner's name, the line's first word.
        total: the fit's epoch count (``train.epochs``).
        start: the epoch it starts from (a resumed fit's checkpoint; 0: from scratch).
        logger: where the lines go and which of them are shown (its effective level).
        stream: the terminal to rewrite in place; None: ``sys.stderr`` (where the CLI's
            log handler writes), used only when it is a terminal.
    """

    def __init__(
        self,
        name: str,
        total: int,
        start: int,
        logger: logging.Logger,
        stream: TextIO | None = None,
    ) -> None:
        self.name, self.total, self.start, self.logger = name, total, start, logger
        self.stream = sys.stderr if stream is None else stream
        self.every_epoch = logger.isEnabledFor(logging.DEBUG)
        self.shown = logger.isEnabledFor(logging.INFO) and not self.every_epoch
        self.in_place = self.shown and _is_terminal(self.stream)
        self.started = self.last_line = time.monotonic()
        self.next_tenth = 1
        self.width = 0  # the in-place line's length, to blank a longer earlier one
        self.state = ""

    def epoch(self, epoch: int, loss: float, val_median_m: float | None = None) -> None:
        """Epoch ``epoch`` (1-based) has ended with training loss ``loss`` (and the
        validation median, metres, when there is a validation walk)."""
        val = f" val {val_median_m:.3g} m" if val_median_m is not None else ""
        if self.every_epoch:
            self.logger.debug("%s: epoch %d loss %.4g%s", self.name, epoch, loss, val)
            return
        if not self.shown:
            return
        self.state = f"{self.name}: {epoch}/{self.total} epochs, loss {loss:.4g}{val}"
        if self.in_place:
            self._rewrite(f"{self.state}{self._eta(epoch)}")
        elif epoch < self.total and epoch * 10 >= self.next_tenth * self.total:
            self.next_tenth = epoch * 10 // self.total + 1
            if time.monotonic() - self.last_line >= LOG_EVERY_S:
                self.last_line = time.monotonic()
                self.logger.info("%s%s", self.state, self._eta(epoch))

    def close(self, stopped_early: bool = False) -> None:
        """The fit has ended: the final state, once, with the time it took."""
        if not self.shown or not self.state:  # nothing trained (a finished fit reused)
            return
        took = time.monotonic() - self.started
        line = f"{self.state} in {took:.1f} s" + (" (stopped early)" if stopped_early else "")
        if self.in_place:
            self._rewrite(line)
            self.stream.write("\n")
            self.stream.flush()
        else:
            self.logger.info("%s", line)

    def _eta(self, epoch: int) -> str:
        done = epoch - self.start
        if done <= 0 or epoch >= self.total:
            return ""
        left = (time.monotonic() - self.started) / done * (self.total - epoch)
        return f", about {_duration(left)} left"

    def _rewrite(self, text: str) -> None:
        # the CLI's log format, so the line reads as the others do
        line = f"locbench: {text}"
        self.stream.write("\r" + line.ljust(self.width))
        self.stream.flush()
        self.width = len(line)


def _is_terminal(stream: TextIO) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):  # a replaced or closed stream
        return False


def _duration(seconds: float) -> str:
    """``42 s``, ``3.5 min``, ``2.1 h``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"

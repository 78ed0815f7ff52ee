"""A fit's console progress: one line per fit, in place on a terminal, every epoch at DEBUG."""

import io
import logging

import pytest

from baselines.learning import progress
from baselines.learning.progress import FitProgress


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def fit(level: int, stream: io.StringIO, caplog, epochs: int = 20) -> list[str]:
    """A fit of ``epochs`` epochs under a logger at ``level``; the lines it logged."""
    logger = logging.getLogger("baselines.learning.test-progress")
    logger.setLevel(level)
    caplog.clear()
    with caplog.at_level(level, logger=logger.name):
        shown = FitProgress("posenet", epochs, 0, logger, stream)
        for epoch in range(1, epochs + 1):
            shown.epoch(epoch, 1.0 / epoch, 0.5 if epoch % 2 else None)
        shown.close()
    return [r.getMessage() for r in caplog.records if r.name == logger.name]


def test_off_a_terminal_a_fit_is_one_line_at_its_end(caplog):
    stream = io.StringIO()
    (line,) = fit(logging.INFO, stream, caplog)
    assert line.startswith("posenet: 20/20 epochs, loss 0.05 in ") and line.endswith(" s")
    assert stream.getvalue() == ""


def test_a_long_fit_off_a_terminal_adds_a_line_per_tenth(caplog, monkeypatch):
    monkeypatch.setattr(progress, "LOG_EVERY_S", 0.0)  # as if every epoch took long
    lines = fit(logging.INFO, io.StringIO(), caplog, epochs=40)
    assert [line.split(",")[0] for line in lines] == [
        *(f"posenet: {4 * i}/40 epochs" for i in range(1, 10)),
        "posenet: 40/40 epochs",
    ]
    assert all("left" in line for line in lines[:-1])


def test_on_a_terminal_the_line_is_rewritten_in_place(caplog):
    stream = Terminal()
    assert fit(logging.INFO, stream, caplog) == []  # nothing through the log handler
    text = stream.getvalue()
    assert text.count("\r") == 21 and text.count("\n") == 1 and text.endswith("\n")
    final = text.rsplit("\r", 1)[1]
    assert final.startswith("locbench: posenet: 20/20 epochs, loss 0.05 in ")


@pytest.mark.parametrize("stream", [io.StringIO, Terminal])
def test_verbose_shows_every_epoch_and_quiet_nothing(caplog, stream):
    out = stream()
    lines = fit(logging.DEBUG, out, caplog)
    assert lines == [
        f"posenet: epoch {e} loss {1.0 / e:.4g}" + (" val 0.5 m" if e % 2 else "")
        for e in range(1, 21)
    ]
    assert out.getvalue() == ""
    assert fit(logging.WARNING, out, caplog) == [] and out.getvalue() == ""

"""The big-input benchmark's files, at a tiny size (the benchmark itself is not a test)."""

import pytest

from locbench.benchmarks import inputs
from locbench.errors import LocbenchError
from locbench.evaluate import EvaluateConfig, evaluate


def test_the_benchmark_inputs_give_the_error_they_promise(tmp_path, capsys):
    inputs.main(["write", str(tmp_path), "--size-mb", "0.05", "--queries", "30"])
    assert (tmp_path / "bad.txt").stat().st_size >= 50_000
    config = EvaluateConfig(
        dataset="cambridge",
        root=tmp_path / "Cambridge",
        predictions=(tmp_path / "bad.txt",),
        names=("bad",),
        out=tmp_path / "run",
    )
    with pytest.raises(
        LocbenchError, match=r"bad.txt:41: 'seq9/not-a-query.png' is neither a test query"
    ):
        evaluate(config)
    inputs.main(["valid", str(tmp_path), "--queries", "30"])
    assert "scene of 30 test frames" in capsys.readouterr().out

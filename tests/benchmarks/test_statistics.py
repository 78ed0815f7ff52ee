"""`locbench bench statistics`: its tables, CSV and figure on a tiny grid, and its options."""

import csv

import pytest

from locbench.benchmarks import statistics
from locbench.simulation import Conditions


def test_a_tiny_run_prints_every_table_and_writes_the_csv_and_figure(tmp_path, capsys):
    out = tmp_path / "out"
    assert statistics.main(["--tables", "2", "--resamples", "100", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    for heading in ("False separation", "Power of the new rule", "Family-wise", "AR(1) rho 0.9"):
        assert heading in text
    assert "One seed, no training noise" in text and "blocks of 10" in text
    with open(out / "statistics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    kinds = {r["kind"] for r in rows}
    assert kinds == {"false_separation", "power", "family_wise", "one_seed_false", "one_seed_power"}
    single = [r for r in rows if r["kind"] == "one_seed_false"]
    grid = {(float(r["rho"]), int(r["frames"])) for r in single}
    assert grid == {(rho, n) for rho in (0.0, 0.5, 0.9, 0.97) for n in (30, 67, 300)}
    false = [r for r in rows if r["kind"] == "false_separation"]
    assert len(false) == 3 * len(statistics.SEEDS) * len(statistics.SIGMAS_M)
    assert all(r["n"] == "2" for r in rows)
    assert (out / "statistics.png").stat().st_size > 10_000


def test_the_report_is_the_same_for_a_seed():
    c = Conditions(resamples=100)
    grid = dict(seeds=(3,), sigmas_m=(1.0,), ratios=(4.0,), power_seeds=(3,), family=2,
                parts=("false", "power", "family"))  # fmt: skip
    first = statistics.measure(c, 3, 7, **grid)
    again = statistics.measure(c, 3, 7, **grid)
    assert first.false_separation == again.false_separation and first.power == again.power
    assert first.family == again.family


@pytest.mark.parametrize("argv", [["--tables", "1"], ["--resamples", "10"], ["--tables", "x"]])
def test_bad_options_exit_with_code_2(argv, capsys):
    with pytest.raises(SystemExit) as stop:
        statistics.main(argv)
    assert stop.value.code == 2
    assert "error:" in capsys.readouterr().err


def test_redraw_reports_a_written_csv_without_simulating(tmp_path, capsys):
    committed = statistics.Path(__file__).parents[2] / "reports" / "statistics" / "statistics.csv"
    assert statistics.main(["--redraw", str(committed), "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "500 simulated tables" in text and "with Holm" in text
    assert (tmp_path / "statistics.png").exists()
    bad = tmp_path / "bad.csv"
    bad.write_text("kind,rate\nfalse_separation,x\n")
    with pytest.raises(SystemExit) as stop:
        statistics.main(["--redraw", str(bad)])
    assert stop.value.code == 2 and "not a statistics.csv" in capsys.readouterr().err

"""The benchmarks' registry (locbench/benchmarks/__init__.py) and `locbench bench`'s dispatch."""

import subprocess
import sys
import types

import pytest

from locbench import benchmarks
from locbench.benchmarks import BENCHMARKS, Benchmark
from locbench.cli import main
from locbench.errors import LocbenchError


def test_importing_locbench_and_its_command_imports_no_benchmark_and_no_baseline():
    """The registry names modules by path: nothing is imported before a benchmark runs."""
    code = (
        "import sys, locbench.cli, locbench.benchmarks\n"
        "print(sorted(m for m in sys.modules if m.startswith(('baselines', "
        "'locbench.benchmarks.'))))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_every_registered_benchmark_loads_as_a_module_with_main():
    for name, benchmark in BENCHMARKS.items():
        module = benchmarks.load(name)
        assert module.__name__ == benchmark.module == f"locbench.benchmarks.{name}"
        assert callable(module.main)
    assert "inputs" not in BENCHMARKS  # run as a module, one case per process


def test_bench_help_offers_the_registry_and_all(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["bench", "--help"])
    assert stop.value.code == 0
    usage = " ".join(capsys.readouterr().out.split("\n\n")[0].split())  # argparse wraps it
    choices = "all,executors,learning,peers,render,scale,statistics,structure"
    assert usage == f"usage: locbench bench [-h] [{{{choices}}}] ..."


@pytest.fixture
def fake_benchmarks(monkeypatch):
    """Two registered benchmarks whose ``main`` records its arguments (and fails for b)."""
    calls = []
    registry = {}
    for name, all_args, status in (("b", ("--whole",), 1), ("a", (), 0)):
        module = types.ModuleType(f"fake_bench_{name}")

        def run(argv, name=name, status=status):
            calls.append((name, argv))
            print(f"{name} ran")
            return status

        module.main = run
        monkeypatch.setitem(sys.modules, module.__name__, module)
        registry[name] = Benchmark(module.__name__, all_args)
    monkeypatch.setattr(benchmarks, "BENCHMARKS", registry)
    return calls


def test_bench_all_runs_every_benchmark_in_name_order_with_its_all_args(fake_benchmarks, capsys):
    assert main(["bench"]) == 1  # the worst status
    assert fake_benchmarks == [("a", []), ("b", ["--whole"])]
    assert capsys.readouterr().out.splitlines() == [
        "== locbench bench a ==",
        "a ran",
        "== locbench bench b ==",
        "b ran",
    ]


def test_in_bench_all_a_benchmark_that_cannot_run_is_one_line_and_the_others_run(
    fake_benchmarks, monkeypatch, capsys
):
    def cannot(argv):
        raise LocbenchError("hloc is not importable: install it with pip")

    monkeypatch.setattr(sys.modules["fake_bench_a"], "main", cannot)
    assert main(["bench"]) == 2
    assert fake_benchmarks == [("b", ["--whole"])]
    out, err = capsys.readouterr()
    assert out.splitlines() == ["== locbench bench a ==", "== locbench bench b ==", "b ran"]
    assert err == "locbench: error: hloc is not importable: install it with pip\n"


def test_bench_name_passes_its_own_arguments(fake_benchmarks, capsys):
    assert main(["bench", "a", "--x", "1"]) == 0
    assert fake_benchmarks == [("a", ["--x", "1"])]
    assert capsys.readouterr().out.splitlines() == ["== locbench bench a ==", "a ran"]


def test_a_benchmark_that_cannot_be_imported_is_a_one_line_error(monkeypatch, capsys):
    monkeypatch.setitem(BENCHMARKS, "render", Benchmark("locbench.benchmarks.no_such_module"))
    with pytest.raises(LocbenchError, match="benchmark 'render' is not available"):
        benchmarks.load("render")
    assert main(["bench", "render"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("locbench: error: benchmark 'render' is not")

"""Benchmarks (not tests): speed figures for this machine, one module each.

``locbench bench NAME`` runs one (``locbench bench`` all of them, in name order): each
module has a ``main(argv) -> int`` that parses its own options and prints its figures.
The registry names each module by its path and imports it only when it runs, so
importing locbench imports no baseline and none of a benchmark's heavy dependencies.
What each measures, and the figures: docs/benchmarks.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import import_module
from types import ModuleType

from locbench.errors import LocbenchError


@dataclass(frozen=True)
class Benchmark:
    """One ``locbench bench NAME``.

    Attributes:
        module: the module path; the module has ``main(argv: list[str]) -> int``.
        all_args: the options ``locbench bench`` (all) passes it.
    """

    module: str
    all_args: tuple[str, ...] = ()


BENCHMARKS = {
    "executors": Benchmark("locbench.benchmarks.executors"),
    "learning": Benchmark("locbench.benchmarks.learning", all_args=("--fit",)),  # whole fits
    "peers": Benchmark("locbench.benchmarks.peers"),
    "render": Benchmark("locbench.benchmarks.render"),
    "scale": Benchmark("locbench.benchmarks.scale", all_args=("--parts", "report")),
    "statistics": Benchmark("locbench.benchmarks.statistics"),
    "structure": Benchmark("locbench.benchmarks.structure"),
}


def load(name: str) -> ModuleType:
    """The module of benchmark ``name``; a LocbenchError when it cannot be imported (a
    dependency missing)."""
    try:
        return import_module(BENCHMARKS[name].module)
    except ImportError as exc:
        raise LocbenchError(f"benchmark {name!r} is not available ({exc})") from None

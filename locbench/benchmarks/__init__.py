"""Benchmarks (not tests): speed figures for this machine, one module each.

``locbench bench NAME`` runs one (``locbench bench`` all of them, in name order): each
module has a ``main(argv) -> int`` that parses its own options and prints its figures.

- ``executors``: one CPU-bound job matrix, serial against Ray;
- ``learning``: the learners' training and inference time per frame (``--fit``: whole fits);
- ``peers``: sfm-sift beside hloc's SIFT pipeline on the same scenes (hloc installed
  from its repository: docs/benchmarks.md; without it, one line and exit code 2);
- ``render``: the synthetic renderer's throughput, SIFT counts, one scene's generation;
- ``scale``: the suite at real dataset sizes, time and peak memory per part (``--parts``:
  ``report``, ``locbench report`` on 7 scenes x 2,000 queries x 7 localizers x 3 seeds;
  sfm-sift, retrieval and the learners fitted on 300 to 4,000 training images, hours:
  ``locbench bench`` runs the report part only);
- ``statistics``: the paired rule on simulated tables (false separation, power, Holm);
- ``structure``: sfm-sift's accuracy, mapping and query time on synthetic scenes;
- ``inputs`` (not a ``locbench bench`` choice; one case per fresh process, ``python -m
  locbench.benchmarks.inputs``): the results reader on big files, time and peak memory.

The registry names each module by its path and imports it only when it runs: importing
locbench imports no baseline (``learning`` and ``structure`` measure the built-in
localizers) and none of a benchmark's heavy dependencies.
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

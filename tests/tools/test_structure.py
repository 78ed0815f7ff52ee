"""The project's structure as tools/structure.py measures it: no import cycle, no long function."""

import ast
import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).parents[2]
# The renderer's numba kernel is one compiled loop; splitting it would cost speed.
LONG_FUNCTIONS_ALLOWED = {"render_tiles"}


def _load_tool():
    """tools/ is repository tooling, not an installed package: import the file by path."""
    spec = importlib.util.spec_from_file_location("structure", ROOT / "tools" / "structure.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("structure", module)  # its dataclass looks its module up
    spec.loader.exec_module(module)
    return module


def test_a_cycle_is_found_through_a_lazy_import_and_a_relative_one():
    tool = _load_tool()
    known = {"pkg", "pkg.a", "pkg.b", "pkg.c"}
    a = ast.parse("def f():\n    from pkg import b\n")  # lazy, inside a function
    b = ast.parse("from .c import thing\n")  # relative: pkg.c
    c = ast.parse("import pkg.a\n")
    graph = {
        "pkg.a": tool.imported_modules(a, "pkg.a", False, known),
        "pkg.b": tool.imported_modules(b, "pkg.b", False, known),
        "pkg.c": tool.imported_modules(c, "pkg.c", False, known),
    }
    assert graph == {"pkg.a": {"pkg", "pkg.b"}, "pkg.b": {"pkg.c"}, "pkg.c": {"pkg.a"}}
    # reaching a submodule through its package is not a dependency on the package's code
    assert tool.strongly_connected(tool.package_imports_only(graph)) == [
        ["pkg.a", "pkg.b", "pkg.c"]
    ]
    assert tool.strongly_connected({"x": {"y"}, "y": set()}) == []


def test_the_project_has_no_import_cycle_and_no_function_over_100_lines():
    found = _load_tool().measure(ROOT)
    assert found.modules > 50 and "locbench.runner" in found.graph
    assert found.cycles == []
    long = [where for length, where in found.functions if length > 100]
    assert [w for w in long if w.split()[-1] not in LONG_FUNCTIONS_ALLOWED] == []


def test_no_module_below_the_cli_imports_it():
    graph = _load_tool().measure(ROOT).graph
    importers = {name for name, targets in graph.items() if "locbench.cli" in targets}
    assert importers <= {"locbench.__main__"}

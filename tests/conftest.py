"""Shared fixtures (tests/ is on the pytest pythonpath: see pyproject.toml), and how the
suite is spread over pytest-xdist's workers."""

import os
from pathlib import Path

import pytest
from testdata import FUZZ_CASES, CambridgeFixture, write_cambridge_scene

# No test downloads the 50 MB ImageNet weights (subprocesses inherit this); the download
# path itself is tested against a local file URL (tests/baselines/learning/test_backbone.py).
os.environ["LOCBENCH_OFFLINE"] = "1"

TESTS = Path(__file__).parent


@pytest.fixture
def cambridge_scene(tmp_path: Path) -> CambridgeFixture:
    """A two-sequence training, one-sequence test Cambridge scene under tmp_path/Cambridge."""
    return write_cambridge_scene(tmp_path / "Cambridge")


# Tests sharing one expensive module- or session-scoped fixture run on one xdist worker
# (--dist loadgroup), which builds it once, as a serial run does.
SHARED_FIXTURE_GROUPS = {
    "miniature_study": "miniature-studies",  # tests/studies/conftest.py: each study run once
    "workdir": "miniature-studies",  # ... and the model cache those runs filled
}
# So do the tests that start engines: tests/test_cluster.py's Slurm and two-node Ray clusters
# (module fixtures, started once), tests/test_executors.py's local Ray instances. One after
# the other, as in a serial run: two Ray instances started at the same moment on a loaded
# two-core machine timed out in Ray's own start-up.
ENGINE_MODULES = ("test_cluster.py", "test_executors.py")


@pytest.hookimpl(tryfirst=True)
def pytest_cmdline_main(config: pytest.Config) -> None:
    """The whole suite (no paths given: ``make test``) runs on one xdist worker per CPU
    (``-n logical``); a run given paths runs in this process (one file: without the workers'
    start-up) unless ``-n`` says otherwise. ``-n 0`` or ``-p no:xdist``: in this process.
    On workers, grouped tests stay together (``--dist loadgroup``) unless ``--dist`` is given."""
    if not config.pluginmanager.hasplugin("xdist"):
        return  # not installed, or -p no:xdist
    if hasattr(config, "workerinput"):
        # A worker parses the command line again, without what was set here: the
        # controller passes the one option a worker needs (pytest_configure_node).
        config.option.loadgroup = config.option.loadgroup or config.workerinput.get("loadgroup")
        return
    whole_suite = config.args_source != pytest.Config.ArgsSource.ARGS
    if config.option.numprocesses is None and whole_suite and not config.getoption("usepdb"):
        config.option.numprocesses = "logical"
    if config.option.numprocesses and config.option.dist == "no":
        config.option.dist = "loadgroup"  # for -n alone too (xdist's load splits the groups)


@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node) -> None:
    """(The controller, for each xdist worker it starts): whether tests go by group."""
    node.workerinput["loadgroup"] = node.config.getvalue("dist") == "loadgroup"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if not config.pluginmanager.hasplugin("xdist"):
        return  # (its marker unknown)
    for item in items:
        groups = {SHARED_FIXTURE_GROUPS.get(name) for name in item.fixturenames} - {None}
        if item.path.parent == TESTS and item.path.name in ENGINE_MODULES:
            groups.add("engines")
        for group in sorted(groups):  # (xdist joins a test's several groups into one)
            item.add_marker(pytest.mark.xdist_group(group))


def pytest_sessionfinish(session: pytest.Session) -> None:
    """An xdist worker hands its fuzz counts to the controller (pytest_testnodedown)."""
    if hasattr(session.config, "workeroutput"):
        session.config.workeroutput["fuzz_cases"] = dict(FUZZ_CASES)


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error) -> None:
    """The controller adds up its workers' fuzz counts and seconds."""
    FUZZ_CASES.update(getattr(node, "workeroutput", {}).get("fuzz_cases", {}))


def pytest_terminal_summary(terminalreporter):
    """How many cases the fuzz suite tried (tests/test_fuzz.py), and how long it took (summed
    over xdist's workers)."""
    if not FUZZ_CASES:
        return
    cases = {k: v for k, v in sorted(FUZZ_CASES.items()) if not k.startswith("seconds: ")}
    seconds = sum(v for k, v in FUZZ_CASES.items() if k.startswith("seconds: "))
    summary = ", ".join(f"{k} {v}" for k, v in cases.items())
    terminalreporter.write_line(f"fuzz: {sum(cases.values())} cases in {seconds:.1f} s ({summary})")

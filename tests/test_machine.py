"""The machine facts a run records: the resolved device, the platform, package versions."""

import subprocess
import sys
import textwrap

import pytest

from locbench import __version__, machine
from locbench.errors import ConfigError


def test_cpu_and_cuda_are_taken_as_given_and_anything_else_names_the_option():
    assert machine.resolve_device("cpu") == "cpu"
    assert machine.resolve_device("cuda") == "cuda"
    with pytest.raises(ConfigError, match="option --device: expected auto, cpu or cuda, got 'gpu'"):
        machine.resolve_device("gpu")


def test_auto_without_an_nvidia_device_node_is_the_cpu(monkeypatch):
    monkeypatch.setattr(machine.glob, "glob", lambda pattern: [])
    assert machine.resolve_device("auto") == "cpu"


def test_machine_info_names_the_device_and_the_python():
    info = machine.machine_info("cpu")
    assert info["device"] == "cpu" and "gpu" not in info
    assert info["python"].count(".") == 2 and info["cpu_count"] >= 1


def test_package_versions_say_which_are_not_installed(monkeypatch):
    monkeypatch.setattr(machine, "TRACKED_PACKAGES", ("numpy", "no-such-package-xyz"))
    versions = machine.package_versions()
    assert versions["locbench"] == __version__
    assert versions["numpy"][0].isdigit()
    assert versions["no-such-package-xyz"] == "not installed"


def test_peak_memory_is_the_programs_own_not_its_parents():
    """A small child of a large parent reports its own peak (``ru_maxrss`` would carry
    the parent's across exec), and a process counts what it touched."""
    script = textwrap.dedent(
        """
        import subprocess, sys
        from locbench.machine import peak_memory_mb
        ballast = bytearray(300 * 2**20)  # zero-filled: every page touched
        child = subprocess.run(
            [sys.executable, "-c",
             "from locbench.machine import peak_memory_mb; print(peak_memory_mb())"],
            capture_output=True, text=True, check=True,
        )
        print(peak_memory_mb(), child.stdout.strip())
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True
    ).stdout
    parent_mb, child_mb = map(float, out.split())
    assert parent_mb >= 300
    assert child_mb < 200


def test_run_child_gives_the_exit_status_and_the_childs_times():
    run = machine.run_child(
        [sys.executable, "-c", "import sys; sum(range(10**6)); sys.exit(3)"], subprocess.DEVNULL
    )
    assert run.status == 3
    assert run.wall_s > 0 and run.cpu_s > 0 and run.max_rss_mb > 0

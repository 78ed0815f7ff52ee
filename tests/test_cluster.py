"""The executors on real engines (tests/clusters.py): a one-node Slurm cluster without
accounting (and, for one test, with accounting through slurmdbd) and a two-node Ray
cluster on loopback. Each test drives ``locbench
compare`` as a user does, with the engine's environment passed to that process
only. Skipped, with the reason, where an engine is not installed (``make
test-cluster`` installs both)."""

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from clusters import RayCluster, SlurmCluster, slurm_missing
from test_cli import TESTS

from locbench import store

MEDIANS = ["median_translation_m", "median_rotation_deg", "localized_fraction"]
INTERRUPTED = "locbench: interrupted; finished jobs are saved and reused next time"

BOOM = '''
from locbench import Localizer


class Boom(Localizer):
    """Raises in fit (a plug-in from a folder on PYTHONPATH only)."""

    def fit(self, train, workdir):
        raise RuntimeError("boom from a folder plug-in")

    def localize(self, sequence):
        return []
'''


@pytest.fixture(scope="module")
def slurm():
    reason = slurm_missing()
    if reason:
        pytest.skip(reason)
    pytest.importorskip("submitit")
    with SlurmCluster() as cluster:
        yield cluster


@pytest.fixture
def slurm_accounting():
    """The same with accounting through slurmdbd (MariaDB): for the one test that
    needs it."""
    reason = slurm_missing(accounting=True)
    if reason:
        pytest.skip(reason)
    with SlurmCluster(accounting=True) as cluster:
        yield cluster


@pytest.fixture(scope="module")
def ray_cluster():
    pytest.importorskip("ray")
    with RayCluster() as cluster:
        yield cluster


def _env(extra_path=(), base=None):
    """This process's environment with the test plug-ins (and ``extra_path``) importable."""
    env = dict(os.environ if base is None else base)
    env.pop("RAY_ADDRESS", None)
    path = [*map(str, extra_path), str(TESTS), env.get("PYTHONPATH", "")]
    env["PYTHONPATH"] = os.pathsep.join(p for p in path if p)
    return env


def _args(scene, tmp_path, localizers, *extra, seeds=1, out="run", sets=()):
    return [
        sys.executable, "-m", "locbench", "compare", "--dataset", "cambridge",
        "--root", str(scene.root), "--localizers", ",".join(localizers), "--seeds", str(seeds),
        "--device", "cpu", "--out", str(tmp_path / out), "--workdir", str(tmp_path / "cache"),
        *[a for s in (f"trace_dir={tmp_path}", *sets) for a in ("--set", s)], *extra,
    ]  # fmt: skip


def _compare(*args, env, timeout=240, **kw):
    return subprocess.run(
        _args(*args, **kw), capture_output=True, text=True, env=env, timeout=timeout
    )


def _medians(run_dir):
    frame = store.read_csv(run_dir / "metrics.csv").set_index(["scene", "localizer", "seed"])
    return frame[[*MEDIANS, "status"]].sort_index()


def _port(address):  # Ray reports the head by the machine's IP, not 127.0.0.1
    return address.rpartition(":")[2]


def _records(run_dir):
    return {p.parent.name: json.loads(p.read_text()) for p in run_dir.glob("jobs/*/job.json")}


def _interrupt(args, env, run_dir, signum, count=1):
    """Start ``args``, send ``signum`` once ``count`` jobs finished; (code, stderr)."""
    process = subprocess.Popen(
        args,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        # as a shell starts it (an ignored SIGINT would be inherited from the test run)
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        deadline = time.time() + 180
        while len(list(run_dir.glob("jobs/*/job.json"))) < count and time.time() < deadline:
            assert process.poll() is None, process.communicate()[1]
            time.sleep(0.2)
        process.send_signal(signum)
        _, err = process.communicate(timeout=120)
    finally:
        process.kill()
    return process.returncode, err


# --- Slurm, accounting off ------------------------------------------------------------


def test_slurm_gives_the_serial_numbers_and_fails_only_the_raising_job(
    slurm, cambridge_scene, tmp_path
):
    localizers = ("mean-pose", "executor_plugins:RaisingLocalizer")
    serial = _compare(cambridge_scene, tmp_path, localizers, seeds=2, out="s", env=_env())
    env = slurm.env(_env())
    ran = _compare(
        cambridge_scene, tmp_path, localizers, "--executor", "slurm", seeds=2, out="r", env=env
    )
    assert serial.returncode == ran.returncode == 1, ran.stderr  # one job failed in each
    assert _medians(tmp_path / "s").equals(_medians(tmp_path / "r"))
    assert "slurm: job states from squeue (sacct does not answer" in ran.stderr
    assert "Bypassing" not in ran.stdout + ran.stderr
    failed = [r for r in _records(tmp_path / "r").values() if r["status"] == "failed"]
    assert len(failed) == 1 and "RuntimeError: a plug-in bug on seed 1" in failed[0]["message"]


@pytest.mark.parametrize(
    "cluster, source",
    [("slurm", "squeue (sacct does not answer"), ("slurm_accounting", "sacct")],
    ids=["without-accounting", "with-accounting"],
)
def test_slurm_resubmits_a_cancelled_task_and_a_killed_worker(
    cambridge_scene, tmp_path, request, cluster, source
):
    # seed 1 of DyingLocalizer kills its own process; one GpuRecorder task is scancelled
    slurm = request.getfixturevalue(cluster)
    env = slurm.env(_env())
    args = _args(
        cambridge_scene, tmp_path,
        ("executor_plugins:GpuRecorderLocalizer", "executor_plugins:DyingLocalizer"),
        "--executor", "slurm", "--retries", "1", seeds=2, sets=("sleep_s=4",),
    )  # fmt: skip
    process = subprocess.Popen(args, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                               env=env)  # fmt: skip
    try:
        deadline, running = time.time() + 120, []
        while not running and time.time() < deadline:
            out = slurm.run("squeue", "-h", "-r", "-t", "RUNNING", "-o", "%i %j",
                             check=False)  # fmt: skip
            # not task 3 (DyingLocalizer seed 1): it must die by itself
            running = [j for j in out.stdout.split()[::2] if not j.endswith("_3")][:1]
            time.sleep(0.3)
        assert running, process.communicate(timeout=5)
        slurm.run("scancel", running[0])
        _, err = process.communicate(timeout=180)  # before: waited for ever
    finally:
        process.kill()
    assert process.returncode == 0, err
    assert f"(Slurm {running[0]}) ended CANCELLED without a result; submitting it again" in err
    assert "ended FAILED without a result; submitting it again" in err  # the killed worker
    assert f"slurm: job states from {source}" in err
    assert "Bypassing" not in err
    records = _records(tmp_path / "run").values()
    assert len(records) == 4 and {r["status"] for r in records} == {"done"}


def test_sigterm_cancels_a_slurm_run_and_a_rerun_submits_only_the_missing(
    slurm, cambridge_scene, tmp_path
):
    signum = signal.SIGTERM  # Ctrl-C takes the same path (tests/test_executors.py, Ray)
    env = slurm.env(_env())
    run_dir = tmp_path / "run"
    # one job at a time, so that the signal lands between two
    args = _args(
        cambridge_scene, tmp_path, ("executor_plugins:GpuRecorderLocalizer",),
        "--executor", "slurm", "--array-parallelism", "1", seeds=3, sets=("sleep_s=2",),
    )  # fmt: skip
    code, err = _interrupt(args, env, run_dir, signum)
    assert code == 128 + signum, err
    assert err.strip().splitlines()[-1] == INTERRUPTED
    assert "Traceback" not in err
    finished = len(_records(run_dir))
    assert 1 <= finished < 3
    deadline = time.time() + 30  # the array's other tasks were cancelled
    while slurm.run("squeue", "-h", "-o", "%i").stdout.split() and time.time() < deadline:
        time.sleep(0.5)
    assert not slurm.run("squeue", "-h", "-o", "%i").stdout.split()
    finished = len(_records(run_dir))  # a task that ended as it was cancelled counts too
    rerun = args[: args.index("--array-parallelism")]  # the rest side by side
    again = subprocess.run(rerun, capture_output=True, text=True, env=env, timeout=240)
    assert again.returncode == 0, again.stderr
    assert f"submitted {3 - finished} job(s)" in again.stderr
    assert again.stderr.count("(reused)") == finished


def test_detached_slurm_run_then_report(slurm, cambridge_scene, tmp_path):
    env = slurm.env(_env())
    run_dir, release = tmp_path / "run", tmp_path / "release"
    detached = _compare(
        cambridge_scene, tmp_path, ("mean-pose", "executor_plugins:GpuRecorderLocalizer"),
        "--executor", "slurm", "--detach", "--array-parallelism", "1",
        sets=(f"hold_file={release}",), env=env,
    )  # fmt: skip
    assert detached.returncode == 0, detached.stderr
    assert "submitted 2 job(s)" in detached.stdout
    report = [sys.executable, "-m", "locbench", "report", str(run_dir)]
    early = subprocess.run(report, capture_output=True, text=True, env=env, timeout=120)
    assert early.returncode == 0, early.stderr
    # on stderr, with the progress: stdout holds the table alone
    assert "submitted Slurm job(s) have no result yet (" in early.stderr
    release.touch()  # the held job may finish now
    deadline = time.time() + 120
    while len(_records(run_dir)) < 2 and time.time() < deadline:
        time.sleep(0.5)
    late = subprocess.run(report, capture_output=True, text=True, env=env, timeout=120)
    assert late.returncode == 0 and "no result yet" not in late.stderr, late.stderr
    metrics = store.read_csv(run_dir / "metrics.csv")
    assert len(metrics) == 2 and set(metrics["status"]) == {"done"}


# --- Ray, two nodes ---------------------------------------------------------------------


def test_ray_cluster_gives_the_serial_numbers_with_plugins_from_folders(
    ray_cluster, cambridge_scene, tmp_path
):
    plugins = tmp_path / "plugins"  # on the driver's PYTHONPATH only, not the cluster's
    plugins.mkdir()
    (plugins / "boom.py").write_text(BOOM)
    localizers = ("mean-pose", "executor_plugins:RayRecorderLocalizer", "boom:Boom")
    env = ray_cluster.env(_env([plugins]))
    serial = _compare(cambridge_scene, tmp_path, localizers, seeds=2, out="s", env=env)
    ran = _compare(
        cambridge_scene, tmp_path, localizers, "--executor", "ray",
        "--address", ray_cluster.address, seeds=2, out="r", env=env,
    )  # fmt: skip
    assert serial.returncode == ran.returncode == 1, ran.stderr  # boom fails in each
    assert _medians(tmp_path / "s").equals(_medians(tmp_path / "r")), ran.stderr
    assert "plug-in code shipped to the cluster" in ran.stderr
    failed = [r for r in _records(tmp_path / "r").values() if r["status"] == "failed"]
    assert {r["localizer"] for r in failed} == {"boom:Boom"}
    assert all("RuntimeError: boom from a folder plug-in" in r["message"] for r in failed)
    traces = [json.loads(p.read_text()) for p in tmp_path.glob("ray-*.json")]
    assert len(traces) == 2
    assert {_port(t["gcs_address"]) for t in traces} == {_port(ray_cluster.address)}


def test_sigterm_on_a_ray_cluster_run_a_killed_worker_and_a_rerun_that_does_the_rest(
    ray_cluster, cambridge_scene, tmp_path
):
    env = ray_cluster.env(_env())
    run_dir = tmp_path / "run"
    args = _args(
        cambridge_scene, tmp_path,
        ("executor_plugins:GpuRecorderLocalizer", "executor_plugins:DyingLocalizer"),
        "--executor", "ray", "--address", ray_cluster.address, seeds=3,
        sets=("sleep_s=2", "stagger_s=2"),
    )  # fmt: skip
    # SIGTERM once seed 1's plug-in bug and both seed-0 jobs are recorded, while no task
    # is finishing: Ray's cancel racing a task's reply aborts the driver (a Ray bug,
    # ray-project/ray#54798), which is not what this test is about
    code, err = _interrupt(args, env, run_dir, signal.SIGTERM, count=3)
    assert code == 128 + signal.SIGTERM, err
    assert err.strip().splitlines()[-1] == INTERRUPTED
    assert "SIGTERM received" not in err and "Traceback" not in err
    finished = len(_records(run_dir))
    assert 1 <= finished < 6
    again = subprocess.run(args, capture_output=True, text=True, env=env, timeout=240)
    assert again.returncode == 0, again.stderr
    assert again.stderr.count("(reused)") == finished
    assert (tmp_path / "died-1").exists()  # seed 1 of DyingLocalizer killed its worker once
    records = _records(run_dir).values()
    assert len(records) == 6 and {r["status"] for r in records} == {"done"}


def test_a_local_ray_run_beside_a_cluster_starts_its_own_instance(
    ray_cluster, cambridge_scene, tmp_path
):
    # as on a login node where a cluster runs and RAY_ADDRESS points at it
    env = {**ray_cluster.env(_env()), "RAY_ADDRESS": ray_cluster.address}
    ran = _compare(
        cambridge_scene, tmp_path, ("executor_plugins:RayRecorderLocalizer",),
        "--executor", "ray", "--workers", "2", env=env,
    )  # fmt: skip
    assert ran.returncode == 0, ran.stderr
    (trace,) = [json.loads(p.read_text()) for p in tmp_path.glob("ray-*.json")]
    assert _port(trace["gcs_address"]) != _port(ray_cluster.address)
    assert "a local instance in" in ran.stderr
    temp = ran.stderr.split("a local instance in ")[1].split(",")[0]
    assert not Path(temp).exists()  # its own folder, removed afterwards


def test_a_plugin_calling_ray_in_a_serial_run_beside_a_cluster_gets_a_local_instance(
    ray_cluster, cambridge_scene, tmp_path
):
    # Ray's first call in a process joins the machine's cluster when RAY_ADDRESS names
    # it, else when the latest `ray start` left its address in $RAY_TMPDIR/ray (/tmp/ray):
    # both are set, so a run that only cleared RAY_ADDRESS would still join through the file
    env = ray_cluster.env(_env())
    machine = Path(tempfile.mkdtemp(prefix="lb-tmp-"))  # short: Ray's socket paths
    env["RAY_ADDRESS"] = ray_cluster.address
    (machine / "ray").mkdir()
    (machine / "ray" / "ray_current_cluster").write_text(ray_cluster.address)
    env["RAY_TMPDIR"] = str(machine)
    try:
        ran = _compare(
            cambridge_scene, tmp_path, ("executor_plugins:RayRecorderLocalizer",), env=env
        )
    finally:
        shutil.rmtree(machine, ignore_errors=True)
    assert ran.returncode == 0, ran.stderr
    (trace,) = [json.loads(p.read_text()) for p in tmp_path.glob("ray-*.json")]
    assert _port(trace["gcs_address"]) != _port(ray_cluster.address)

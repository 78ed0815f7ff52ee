"""Executors: Ray (a local instance with logical GPUs) and Slurm (submitit's local
executor, and the sbatch script it writes) give the serial run's numbers, place GPU
jobs on distinct devices and survive faults."""

import json
import os
import shutil
import socket
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from runfolders import assert_one_error, call
from snapshots import snapshot
from test_cli import TESTS, assert_one_line_error, locbench, run_args
from testdata import QUICK_RETRIEVAL

from locbench import store
from locbench.errors import ConfigError
from locbench.executors import RayExecutor, SlurmExecutor, plugin_modules
from locbench.runner import RunConfig, run

ray = pytest.importorskip("ray")
pytest.importorskip("submitit")

MEDIANS = ["median_translation_m", "median_rotation_deg", "localized_fraction"]


@pytest.fixture(scope="module")
def ray_instance():
    """One local Ray instance for the module: 4 CPUs and 4 logical GPUs (no GPU here);
    its own, in its own folder, whatever runs on the machine (RAY_ADDRESS included)."""
    temp = tempfile.mkdtemp(prefix="lb-ray-test-")  # short: Ray's socket paths are limited
    ray.init(
        address="local",
        num_cpus=4,
        num_gpus=4,
        include_dashboard=False,
        _temp_dir=temp,
        runtime_env={"env_vars": {"PYTHONPATH": str(TESTS)}},
    )
    yield
    ray.shutdown()
    shutil.rmtree(temp, ignore_errors=True)


@pytest.fixture
def traces(tmp_path):
    folder = tmp_path / "traces"
    folder.mkdir()
    return folder


def _config(scene, tmp_path, localizers, out, **kw):
    return RunConfig(
        dataset="cambridge",
        root=scene.root,
        localizers=localizers,
        out=tmp_path / out,
        workdir=tmp_path / f"cache-{out}",
        **kw,
    )


def _medians(run_dir):
    frame = store.read_csv(run_dir / "metrics.csv").set_index(["scene", "localizer", "seed"])
    return frame[MEDIANS].sort_index()


def test_ray_gives_the_serial_runs_numbers(cambridge_scene, tmp_path, ray_instance):
    localizers = ("mean-pose", "retrieval", "plugins:FirstPoseLocalizer")
    quick = {"retrieval": QUICK_RETRIEVAL}
    serial = run(
        _config(cambridge_scene, tmp_path, localizers, "serial", seeds=(0, 1), overrides=quick)
    )
    parallel = run(
        _config(cambridge_scene, tmp_path, localizers, "ray", seeds=(0, 1), overrides=quick),
        RayExecutor(),
    )
    assert len(parallel.records) == 6 and not parallel.failed
    assert _medians(serial.run_dir).equals(_medians(parallel.run_dir))
    again = run(
        _config(cambridge_scene, tmp_path, localizers, "ray", seeds=(0, 1), overrides=quick),
        RayExecutor(),
    )
    assert all(r.get("reused") for r in again.records)


def test_ray_places_gpu_jobs_on_distinct_devices(cambridge_scene, tmp_path, ray_instance, traces):
    result = run(
        _config(
            cambridge_scene,
            tmp_path,
            ("executor_plugins:GpuRecorderLocalizer",),
            "gpu",
            seeds=tuple(range(8)),
            overrides={"sleep_s": 1.0, "trace_dir": str(traces)},
        ),
        RayExecutor(),
    )
    assert len(result.records) == 8 and not result.failed
    runs = [json.loads(p.read_text()) for p in sorted(traces.glob("gpu-*.json"))]
    assert len(runs) == 8 and {r["device"] for r in runs} == {"cuda"}
    assert all(r["cuda_visible_devices"] not in (None, "") for r in runs)
    for a in runs:
        for b in runs:
            overlap = a["start"] < b["end"] and b["start"] < a["end"]
            if a is not b and overlap:
                assert a["cuda_visible_devices"] != b["cuda_visible_devices"]
    assert max(len({r["cuda_visible_devices"] for r in runs}), 1) > 1  # they ran side by side


def test_ray_records_a_raising_job_and_retries_a_dead_worker(
    cambridge_scene, tmp_path, ray_instance, traces
):
    localizers = ("executor_plugins:RaisingLocalizer", "executor_plugins:DyingLocalizer")
    config = _config(
        cambridge_scene,
        tmp_path,
        localizers,
        "faults",
        seeds=(0, 1, 2),
        overrides={"trace_dir": str(traces)},
    )
    result = run(config, RayExecutor(max_retries=1))
    status = {(r["localizer"].split(":")[1], r["seed"]): r["status"] for r in result.records}
    assert status.pop(("RaisingLocalizer", 1)) == "failed"
    assert set(status.values()) == {"done"}  # the dead worker's job was retried and finished
    raised = next(r for r in result.records if r["status"] == "failed")
    assert "RuntimeError: a plug-in bug on seed 1" in raised["message"]
    log = store.job_dir(config.out, raised["job_id"]) / "log.txt"
    assert "Traceback" in log.read_text()
    metrics = store.read_csv(config.out / "metrics.csv")
    assert len(metrics) == 6 and (metrics["status"] == "failed").sum() == 1


def test_ray_records_a_worker_that_always_dies(cambridge_scene, tmp_path, ray_instance, traces):
    config = _config(
        cambridge_scene,
        tmp_path,
        ("executor_plugins:DyingLocalizer",),
        "dies",
        seeds=(0, 1),
        overrides={"always": True, "trace_dir": str(traces)},
    )
    result = run(config, RayExecutor(max_retries=1))
    failed = {r["seed"]: r for r in result.records if r["status"] == "failed"}
    assert set(failed) == {1} and "worker failed" in failed[1]["message"]
    assert len(result.records) == 2


def test_ray_already_initialized_is_used_only_when_it_is_the_one_asked_for(ray_instance):
    own = ray.get_runtime_context().gcs_address
    with RayExecutor(address=own) as executor:  # the caller's instance, by its address
        assert executor.gpus() == 4
    assert ray.is_initialized()  # the caller's to shut down, not the executor's
    with socket.socket() as other:  # something answers there, but not this process's Ray
        other.bind(("127.0.0.1", 0))
        other.listen()
        address = f"127.0.0.1:{other.getsockname()[1]}"
        with pytest.raises(ConfigError, match=f"option --address {address}: Ray in this proc"):
            RayExecutor(address=address).__enter__()  # before: ran on the local instance
    with pytest.raises(ConfigError, match="option --workers 2: .* with 4 CPU"):
        RayExecutor(workers=2).__enter__()
    # a driver that joined a cluster (this process's instance, seen from another process)
    code = (
        "import sys, ray\n"
        "from locbench.errors import ConfigError\n"
        "from locbench.executors import RayExecutor\n"
        "ray.init(address=sys.argv[1], include_dashboard=False, logging_level='ERROR')\n"
        "with RayExecutor(address=sys.argv[1]) as executor:\n"
        "    print('joined', executor.gpus())\n"
        "try:\n"
        "    RayExecutor().__enter__()\n"
        "except ConfigError as exc:\n"
        "    print(exc)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    out = subprocess.run(
        [sys.executable, "-c", code, own], capture_output=True, text=True, env=env, timeout=120
    )
    assert out.returncode == 0, out.stderr
    joined, refused = out.stdout.strip().splitlines()
    assert joined == "joined 4"
    assert refused.startswith(
        f"option --address: not given (a local instance of this run's own), but Ray in this "
        f"process is already connected to the cluster at {own}; give --address {own}"
    )


def test_slurm_local_executor_runs_the_matrix(cambridge_scene, tmp_path, monkeypatch):
    monkeypatch.setenv("PYTHONPATH", str(TESTS))  # jobs import the test plug-ins
    config = _config(
        cambridge_scene, tmp_path, ("mean-pose", "plugins:FirstPoseLocalizer"), "slurm"
    )
    executor = SlurmExecutor(folder=tmp_path / "submitit", cluster="local", time_min=5)
    result = run(config, executor)
    assert len(result.records) == 2 and not result.failed
    serial = run(
        _config(cambridge_scene, tmp_path, ("mean-pose", "plugins:FirstPoseLocalizer"), "s")
    )
    assert _medians(serial.run_dir).equals(_medians(result.run_dir))


def test_slurm_script_has_the_array_resources_and_directives(cambridge_scene, tmp_path):
    fake = tmp_path / "bin"
    fake.mkdir()
    calls = tmp_path / "sbatch-calls.txt"
    sbatch = fake / "sbatch"
    count = f"$(wc -l < {calls})"
    sbatch.write_text(  # a new job id per call, as Slurm gives
        f'#!/bin/sh\necho "$@" >> {calls}\necho "Submitted batch job $((4241 + {count}))"\n'
    )
    sbatch.chmod(sbatch.stat().st_mode | stat.S_IEXEC)
    srun = fake / "srun"  # submitit checks that it is on a Slurm cluster
    srun.write_text("#!/bin/sh\nexit 0\n")
    srun.chmod(srun.stat().st_mode | stat.S_IEXEC)
    env = {
        **os.environ,
        "PATH": f"{fake}{os.pathsep}{os.environ['PATH']}",
        "PYTHONPATH": str(TESTS),
    }
    out = subprocess.run(
        [sys.executable, "-m", "locbench", "compare", "--dataset", "cambridge",
         "--root", str(cambridge_scene.root), "--localizers", "mean-pose,posenet",
         "--seeds", "2", "--out", str(tmp_path / "run"), "--workdir", str(tmp_path / "cache"),
         "--set", "posenet.backbone.weights=random",  # cuda jobs take the paper preset
         "--executor", "slurm", "--partition", "gpu", "--gpus-per-job", "1", "--time-limit", "90",
         "--array-parallelism", "3", "--sbatch", "account=lab", "--detach"],
        capture_output=True, text=True, env=env, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "submitted 4 job(s)" in out.stdout
    scripts = sorted((tmp_path / "run" / ".submitit").glob("*_submission.sh"))
    assert len(scripts) == 2  # one array per resource class: CPU-only, GPU
    texts = [s.read_text() for s in scripts]
    gpu = next(t for t in texts if "--gpus-per-node=1" in t)
    cpu = next(t for t in texts if "--gpus-per-node" not in t)
    for text in (gpu, cpu):
        assert "#SBATCH --array=0-1%2" in text  # submitit caps --array-parallelism 3 at 2 jobs
        assert "#SBATCH --partition=gpu" in text and "#SBATCH --account=lab" in text
        assert "#SBATCH --time=90" in text
    assert "#SBATCH --cpus-per-task=1" in gpu and "#SBATCH --cpus-per-task=2" not in cpu
    assert not (tmp_path / "run" / "jobs").exists()  # nothing ran here


def test_ctrl_c_during_a_ray_run_keeps_finished_jobs_and_a_rerun_does_the_rest(
    cambridge_scene, tmp_path
):
    import signal
    import time

    run_dir = tmp_path / "run"
    args = [
        sys.executable, "-m", "locbench", "compare", "--dataset", "cambridge",
        "--root", str(cambridge_scene.root),
        "--localizers", "executor_plugins:GpuRecorderLocalizer",
        "--set", f"trace_dir={tmp_path}", "--set", "sleep_s=1", "--device", "cpu", "--seeds", "6",
        "--out", str(run_dir), "--workdir", str(tmp_path / "cache"),
        "--executor", "ray", "--workers", "1",
    ]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(TESTS)}
    # A child inherits an ignored SIGINT (an earlier test's engine may leave it so), and
    # Python then installs no KeyboardInterrupt handler: restore the default, as a shell has.
    process = subprocess.Popen(
        args,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.time() + 240
    while not list(run_dir.glob("jobs/*/job.json")) and time.time() < deadline:
        time.sleep(0.2)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 130, err
    assert "interrupted; finished jobs are saved" in err
    finished = {p.parent.name for p in run_dir.glob("jobs/*/job.json")}
    assert 1 <= len(finished) < 6
    again = subprocess.run(args, capture_output=True, text=True, env=env, timeout=300)
    assert again.returncode == 0, again.stderr
    assert again.stderr.count("(reused)") == len(finished)
    assert len(store.read_csv(run_dir / "metrics.csv")) == 6


def _process_table() -> dict[int, tuple[int, str, str]]:
    """{pid: (parent pid, start time, state)} of every process in /proc."""
    table = {}
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            fields = (proc / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue  # gone
        table[int(proc.name)] = (int(fields[1]), fields[19], fields[0])
    return table


def _descendants(pid: int) -> list[tuple[int, str]]:
    """(pid, start time) of every live descendant of ``pid``."""
    table = _process_table()
    found, todo = [], [pid]
    while todo:
        parent = todo.pop()
        for child, (ppid, start, state) in table.items():
            if ppid == parent and state != "Z":
                found.append((child, start))
                todo.append(child)
    return found


def _alive(process: tuple[int, str]) -> bool:
    """Whether ``(pid, start time)`` still runs (the same process, not a zombie)."""
    entry = _process_table().get(process[0])
    return entry is not None and entry[1] == process[1] and entry[2] != "Z"


def test_kill_9_of_a_ray_run_takes_its_local_instance_with_it(cambridge_scene, tmp_path):
    import signal
    import time

    args = [
        sys.executable, "-m", "locbench", "compare", "--dataset", "cambridge",
        "--root", str(cambridge_scene.root),
        "--localizers", "executor_plugins:GpuRecorderLocalizer", "--device", "cpu",
        "--set", f"trace_dir={tmp_path}", "--set", f"hold_file={tmp_path / 'never'}",
        "--out", str(tmp_path / "run"), "--workdir", str(tmp_path / "cache"),
        "--executor", "ray", "--workers", "1",
    ]  # fmt: skip
    log = tmp_path / "stderr.txt"
    with log.open("w") as err:
        process = subprocess.Popen(
            args,
            stdout=subprocess.DEVNULL,
            stderr=err,
            env={**os.environ, "PYTHONPATH": str(TESTS)},
        )
    instance, temp = [], None
    try:
        deadline = time.time() + 240
        while not (tmp_path / "held-0").exists():  # the job runs on a Ray worker
            assert process.poll() is None and time.time() < deadline, log.read_text()
            time.sleep(0.2)
        temp = Path(log.read_text().split("a local instance in ")[1].split(",")[0])
        instance = _descendants(process.pid)  # gcs_server, raylet, its agents and workers
        assert len(instance) >= 4, instance
        process.send_signal(signal.SIGKILL)  # no handler, no atexit, no finally
        process.wait()
        deadline = time.time() + 60
        while (any(map(_alive, instance)) or temp.exists()) and time.time() < deadline:
            time.sleep(0.5)
        assert not [p for p in instance if _alive(p)], log.read_text()
        assert not temp.exists()
    finally:
        process.kill()
        for pid, _ in filter(_alive, instance):  # what a failure left
            os.kill(pid, signal.SIGKILL)
        if temp is not None:
            shutil.rmtree(temp, ignore_errors=True)


def _fake_slurm(tmp_path, squeue_lines):
    """sbatch, srun, sacct (accounting off), squeue (prints ``squeue_lines``) and scancel
    (records its arguments) as shell scripts in tmp_path/bin."""
    fake = tmp_path / "bin"
    fake.mkdir()
    scripts = {
        "sbatch": "echo 'Submitted batch job 77'",
        "srun": "exit 0",
        "sacct": "echo 'Slurm accounting storage is disabled' >&2; exit 1",
        "squeue": "".join(f"echo '{line}'\n" for line in squeue_lines) or "true",
        "scancel": f'echo "$@" >> {tmp_path / "scancel.txt"}',
    }
    for name, body in scripts.items():
        (fake / name).write_text(f"#!/bin/sh\n{body}\n")
        (fake / name).chmod(0o755)
    return fake


@pytest.mark.parametrize(
    "squeue, message",
    [
        (["77 RUNNING"], "Slurm job 77 gave no result within 2 s; cancelled"),
        ([], "worker failed: Slurm job 77 ended GONE without a result"),
    ],
    ids=["past-its-deadline", "no-longer-listed"],
)
def test_slurm_without_accounting_ends_a_job_without_result(
    cambridge_scene, tmp_path, monkeypatch, caplog, squeue, message
):
    fake = _fake_slurm(tmp_path, squeue)
    monkeypatch.setenv("PATH", f"{fake}{os.pathsep}{os.environ['PATH']}")
    config = _config(cambridge_scene, tmp_path, ("mean-pose",), "run")
    executor = SlurmExecutor(folder=tmp_path / "submitit", deadline_s=2, poll_s=0.5, max_retries=0)
    with caplog.at_level("INFO", logger="locbench"):
        result = run(config, executor)  # before: waited for ever
    (record,) = result.records
    assert record["status"] == "failed" and message in record["message"]
    assert (
        f"(log: {config.out.resolve() / 'jobs' / record['job_id'] / 'log.txt'})"
        in (record["message"])
    )
    assert "slurm: job states from squeue (sacct does not answer" in caplog.text
    assert "Bypassing" not in caplog.text
    cancelled = (tmp_path / "scancel.txt").read_text() if squeue else ""
    assert ("77" in cancelled) == bool(squeue)


@pytest.mark.parametrize(
    "args, fragments",
    [
        (["--workers", "2"], ["option --workers: only with --executor ray", "is serial"]),
        (["--address", "auto"], ["option --address: only with --executor ray"]),
        (["--executor", "ray", "--partition", "gpu"], ["--partition: only with --executor slurm"]),
        (["--executor", "slurm", "--workers", "2"], ["--workers: only with --executor ray"]),
        (["--executor", "ray", "--time-limit", "5"], ["--time-limit: only with --executor slurm"]),
        (
            ["--executor", "ray", "--address", "127.0.0.1:1", "--workers", "2"],
            ["option --workers: the CPUs of a local Ray instance, not with --address"],
        ),
    ],
)
def test_executor_options_that_do_not_apply_are_one_line_errors(
    cambridge_scene, tmp_path, capsys, args, fragments
):
    # in this process (an interpreter start a case fewer): the console script's one-line
    # errors are test_cli's and test_an_unreachable_ray_address_is_one_error_naming_it's
    code, _, err = call(
        capsys, *run_args(cambridge_scene, tmp_path, "--out", tmp_path / "r", *args)
    )
    assert_one_line_error(subprocess.CompletedProcess((), code, "", err), *fragments)
    assert not (tmp_path / "r").exists()


def test_a_malformed_ray_address_is_one_error(cambridge_scene, tmp_path, capsys):
    # in this process, whether or not its Ray is initialized (an earlier test's): the
    # address is read either way
    args = ("--executor", "ray", "--address", "localhost:notaport")
    code, _, err = call(
        capsys, *run_args(cambridge_scene, tmp_path, "--out", tmp_path / "r", *args)
    )
    assert_one_line_error(subprocess.CompletedProcess((), code, "", err), "expected HOST:PORT")
    assert not (tmp_path / "r").exists()


def test_an_unreachable_ray_address_is_one_error_naming_it(cambridge_scene, tmp_path):
    with socket.socket() as sock:  # a port nothing listens on
        sock.bind(("127.0.0.1", 0))
        address = f"127.0.0.1:{sock.getsockname()[1]}"
    out = locbench(*run_args(cambridge_scene, tmp_path, "--executor", "ray", "--address", address))
    assert_one_line_error(out, f"option --address {address}: no Ray cluster answers")


def test_plugin_modules_ships_what_is_not_installed(tmp_path, monkeypatch):
    package = tmp_path / "labplug"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "model.py").write_text("")
    (tmp_path / "single.py").write_text("")
    monkeypatch.syspath_prepend(str(tmp_path))
    specs = {"labplug.model:Net", "single:Net", "mean-pose", "locbench.baselines:X", "numpy:X"}
    assert plugin_modules(specs) == [
        str(package.resolve()),
        str((tmp_path / "single.py").resolve()),
    ]


@pytest.fixture(params=["slurm-installed", "stand-in"])
def sbatch_without_controller(request, tmp_path, monkeypatch):
    """sbatch with no controller answering: Debian's, given a configuration whose
    controller port nothing listens on, or a stand-in that answers as it does."""
    if request.param == "slurm-installed":
        if shutil.which("sbatch") is None or shutil.which("srun") is None:
            pytest.skip("Slurm is not installed (make cluster-packages)")
        with socket.socket() as sock:  # a port nothing listens on
            sock.bind(("127.0.0.1", 0))
            port = sock.getsockname()[1]
        conf = tmp_path / "slurm.conf"
        conf.write_text(
            f"ClusterName=none\nSlurmctldHost={socket.gethostname()}(127.0.0.1)\n"
            f"SlurmctldPort={port}\nMessageTimeout=1\nAuthType=auth/munge\n"
            "NodeName=n NodeAddr=127.0.0.1 CPUs=1\nPartitionName=debug Nodes=n Default=YES\n"
        )
        monkeypatch.setenv("SLURM_CONF", str(conf))
    else:
        fake = tmp_path / "bin"
        fake.mkdir()
        refused = "sbatch: error: Batch job submission failed: Unable to contact slurm controller"
        for name, body in {"sbatch": f"echo '{refused} (connect failure)' >&2; exit 1",
                           "srun": "exit 0"}.items():  # fmt: skip
            (fake / name).write_text(f"#!/bin/sh\n{body}\n")
            (fake / name).chmod(0o755)
        monkeypatch.setenv("PATH", f"{fake}{os.pathsep}{os.environ['PATH']}")


def test_a_failed_slurm_start_is_one_line_and_leaves_the_run_folder_as_it_was(
    cambridge_scene, tmp_path, capsys, sbatch_without_controller
):
    run_dir = tmp_path / "r"
    args = (*run_args(cambridge_scene, tmp_path, "--out", run_dir),
            "--workdir", tmp_path / "cache", "--device", "cpu")  # fmt: skip
    code, _, err = call(capsys, *args)
    assert code == 0, err
    before = snapshot(run_dir)
    code, _, err = call(capsys, *args, "--seeds", "2", "--executor", "slurm")
    assert_one_error(
        code, err, "option --executor slurm: sbatch: error: Batch job submission failed: "
        "Unable to contact slurm controller"
    )  # fmt: skip
    assert err.count("Unable to contact slurm controller") == 1  # not submitit's print too
    assert snapshot(run_dir) == before  # no .submitit scripts or pickles left

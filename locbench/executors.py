"""Where jobs run: in this process, as Ray tasks, or as Slurm job arrays (submitit).

An executor runs a list of :class:`~locbench.jobs.JobSpec` through
:func:`locbench.jobs.execute` and returns the records it got back; the aggregate files
are written afterwards from the job folders alone (:mod:`locbench.aggregate`). What each
engine does, retries and time limits: docs/clusters.md.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import sysconfig
import tempfile
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from locbench import jobs, store
from locbench.errors import ConfigError, FolderTaken, LocbenchError
from locbench.jobs import JobSpec
from locbench.localizer import Resources
from locbench.machine import resolve_device

log = logging.getLogger(__name__)

EXECUTORS = ("serial", "ray", "slurm")

# The executors each command-line option applies to (any other is a one-line error).
OPTIONS: dict[str, tuple[str, ...]] = {
    "--address": ("ray",),
    "--workers": ("ray",),
    "--retries": ("ray", "slurm"),
    "--partition": ("slurm",),
    "--time-limit": ("slurm",),
    "--gpus-per-job": ("slurm",),
    "--cpus-per-job": ("slurm",),
    "--array-parallelism": ("slurm",),
    "--sbatch": ("slurm",),
    "--detach": ("slurm",),
}


@runtime_checkable
class Executor(Protocol):
    """What the runner asks of an executor (:class:`SerialExecutor`, :class:`RayExecutor`,
    :class:`SlurmExecutor`): a context manager that holds its engine while the jobs run.

    Attributes:
        name: the ``--executor`` value (named in errors).
    """

    name: str

    def __enter__(self) -> Executor: ...

    def __exit__(self, *exc: object) -> None: ...

    def gpus(self) -> int:
        """GPUs this executor can give a job (0: none)."""
        ...

    def resources(self, declared: Resources) -> Resources:
        """The CPUs and GPUs a job gets when its localizer declares ``declared``."""
        ...

    def run(self, specs: Sequence[JobSpec]) -> list[dict]:
        """Run every job (:func:`locbench.jobs.execute`) and return the records it got
        back, in the order they came."""
        ...


def check_options(name: str, given: Iterable[str]) -> None:
    """Refuse options (``OPTIONS``' keys) that the executor ``name`` would ignore."""
    wrong = [
        f"option {option}: only with --executor {' or '.join(OPTIONS[option])}"
        for option in given
        if name not in OPTIONS[option]
    ]
    if wrong:
        raise ConfigError(f"{'; '.join(wrong)} (this run's executor is {name})")


class Progress:
    """Counts jobs done / running / failed / pending and logs one line per finished job,
    with the elapsed time and an estimate of what is left."""

    def __init__(self, total: int, slots: int = 1):
        self.total, self.slots = total, max(1, slots)
        self.done = self.failed = 0
        self.started = time.time()
        self.durations: list[float] = []

    def finished(self, record: Mapping[str, Any], seconds: float | None = None) -> None:
        if record.get("status") == "done":
            self.done += 1
        else:
            self.failed += 1
        if seconds is not None and not record.get("reused"):
            self.durations.append(seconds)
        finished = self.done + self.failed
        in_flight = self.total - finished
        running = min(in_flight, self.slots)
        elapsed = time.time() - self.started
        eta = ""
        if self.durations and in_flight:
            per_job = sum(self.durations) / len(self.durations) / self.slots
            eta = f", about {per_job * in_flight / 60:.1f} min left"
        metrics = record.get("metrics") or {}
        what = f"{record.get('scene')} {record.get('localizer')} seed {record.get('seed')}"
        if record.get("status") == "done" and metrics:
            result = (
                # a job of a non-metric scene records its units: model units (u)
                f"median {metrics['median_translation_m']:.3g} {record.get('units') or 'm'}, "
                f"{metrics['median_rotation_deg']:.3g}°, "
                f"localized {100 * metrics['localized_fraction']:.0f}%"
            )
        else:
            result = f"FAILED: {record.get('message')}"
        cost = (
            "reused"
            if record.get("reused")
            else f"{float(record.get('fit_s') or 0) + float(record.get('localize_s') or 0):.1f} s"
        )
        log.info(
            "[%d done, %d running, %d failed, %d pending; %.1f min%s] %s: %s (%s)",
            self.done,
            running,
            self.failed,
            in_flight - running,
            elapsed / 60,
            eta,
            what,
            result,
            cost,
        )


class SerialExecutor:
    """Every job in this process, one after the other, each with the CPUs its
    localizer declares (as under Ray, so that both compute the same numbers).

    A plug-in that calls Ray in a job (``ray.get_runtime_context()``: Ray's first call in
    a process connects it) gets a local instance of this run's own, stopped when the jobs
    are done, never the machine's cluster (:func:`_local_ray_only`).
    """

    name = "serial"

    def __enter__(self) -> SerialExecutor:
        return self

    def __exit__(self, *exc) -> None:
        return None

    def gpus(self) -> int:
        """GPUs this executor can give jobs: this machine's, if torch sees one."""
        return 1 if resolve_device("auto") == "cuda" else 0

    def resources(self, declared: Resources) -> Resources:
        return Resources(declared.cpus, min(declared.gpus, 1))

    def run(self, specs: Sequence[JobSpec]) -> list[dict]:
        progress = Progress(len(specs))
        records = []
        with _local_ray_only():
            for spec in specs:
                t0 = time.time()
                record = jobs.execute(spec)
                records.append(record)
                progress.finished(record, time.time() - t0)
        return records


@contextlib.contextmanager
def _local_ray_only():
    """Within: Ray's first call in this process (which connects it) starts a local
    instance (``RAY_ADDRESS=local``) instead of joining the cluster that ``RAY_ADDRESS``
    names or the machine's latest ``ray start`` (its address in ``/tmp/ray``); an
    instance started so is shut down afterwards. A connection made before stays."""
    connected = _ray_initialized()
    previous = os.environ.get("RAY_ADDRESS")
    os.environ["RAY_ADDRESS"] = "local"
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop("RAY_ADDRESS", None)
        else:
            os.environ["RAY_ADDRESS"] = previous
        if not connected and _ray_initialized():
            import ray

            ray.shutdown()


def _ray_initialized() -> bool:
    """Whether this process is connected to Ray (not imported: not connected; importing
    Ray to ask takes seconds)."""
    ray = sys.modules.get("ray")
    return ray is not None and ray.is_initialized()


def _submit_only_missing(specs: Sequence[JobSpec], progress: Progress) -> tuple[list, list]:
    """(records of the jobs whose folders already hold their results, specs still to
    run): a rerun sends only the missing jobs to the engine."""
    records, todo = [], []
    for spec in specs:
        record = jobs.finished_record(spec)
        if record is None:
            todo.append(spec)
        else:
            records.append(record)
            progress.finished(record)
    return records, todo


def _failure_message(headline: str, text: str, spec: JobSpec) -> str:
    """One line: what happened, the last line of what the job left, where its log is."""
    last = _last_line(text)
    detail = f": {last}" if last and last not in headline else ""
    return f"{headline}{detail} (log: {spec.directory / jobs.LOG_FILE})"


def _last_line(text: str) -> str:
    lines = [line.strip() for line in str(text).splitlines()]
    lines = [line for line in lines if line and set(line) != {"-"}]
    return lines[-1] if lines else ""


def _execute_on_worker(spec: Mapping[str, Any]) -> dict:
    """A Ray task or Slurm array element: log like the driver, then run the job."""
    logging.basicConfig(format="locbench: %(message)s", stream=sys.stderr, level=logging.WARNING)
    for name in ("locbench", "baselines"):
        logging.getLogger(name).setLevel(logging.INFO)
    return jobs.execute(spec)


class RayExecutor:
    """Ray tasks: a local instance on this machine, or an existing cluster.

    Without ``address`` the instance is this run's own (in a temporary folder of its
    own, removed afterwards): a cluster running on the machine, ``RAY_ADDRESS`` or
    ``/tmp/ray`` are never joined. It ends with this process however that ends: a
    watchdog (:mod:`locbench.reaper`) kills what is left of it and removes its folder
    once this process is gone, ``kill -9`` included. A process already connected to
    Ray (the caller's ``ray.init()``) keeps that connection when it is the one asked for
    (its address, or no address and an instance the process started) and is refused
    otherwise, a one-line error naming the option. On a cluster, a plug-in given as
    ``module:Class`` that is not installed where locbench is travels with its tasks (its
    module file or package folder, through Ray's ``runtime_env`` ``py_modules``).

    Args:
        address: None starts a local instance (``workers`` CPUs); ``auto`` or
            ``HOST:PORT`` joins a running cluster.
        workers: CPUs of the local instance (None: all of this machine's).
        max_retries: how often a task whose worker process died is run again.
    """

    name = "ray"

    def __init__(
        self, address: str | None = None, workers: int | None = None, max_retries: int = 2
    ):
        if address is not None and workers is not None:
            raise ConfigError(
                "option --workers: the CPUs of a local Ray instance, not with --address "
                "(a cluster has the CPUs it was started with)"
            )
        self.address, self.workers, self.max_retries = address, workers, max_retries
        self._owned = False
        self._temp_dir: str | None = None
        self._reaper: subprocess.Popen | None = None

    def __enter__(self) -> RayExecutor:
        try:
            import ray
        except ImportError:
            raise ConfigError(
                "option --executor ray: Ray is not installed (pip install 'locbench[ray]')"
            ) from None
        if ray.is_initialized():  # the caller's own instance (tests, notebooks)
            self._check_joined()
            return self
        self._init()
        where = self.address or f"a local instance in {self._temp_dir}"
        log.info("ray: %s, %g CPU(s)", where, self._cluster().get("CPU", 0))
        return self

    def _check_joined(self) -> None:
        """Refuse the Ray this process is already connected to when it is not the one
        asked for: ``address`` names another instance, or no ``address`` (this run's own
        local instance) while connected to a cluster, or ``workers`` CPUs that the
        local instance does not have. Ray keeps one connection per process, so the
        only remedy is the caller's (``ray.shutdown()``, or a process of its own)."""
        import ray

        connected, started_here = _connected_ray()
        where = (
            f"its own local instance at {connected}"
            if started_here
            else f"the cluster at {connected or 'an address Ray does not tell (Ray Client)'}"
        )
        remedy = "call ray.shutdown() first, or run in a process of its own"
        if self.address is not None:
            wanted = ray_address(self.address)
            if connected is None or _canonical(wanted) != _canonical(connected):
                raise ConfigError(
                    f"option --address {self.address}: Ray in this process is already "
                    f"connected to {where}; {remedy}"
                )
        elif not started_here:
            raise ConfigError(
                f"option --address: not given (a local instance of this run's own), but Ray "
                f"in this process is already connected to {where}; give --address "
                f"{connected or 'ray://HOST:PORT'}, or {remedy}"
            )
        elif self.workers is not None:
            cpus = ray.cluster_resources().get("CPU", 0)
            if cpus != self.workers:
                raise ConfigError(
                    f"option --workers {self.workers}: Ray in this process already runs "
                    f"{where} with {cpus:g} CPU(s); {remedy}"
                )

    def _init(self, runtime_env: Mapping[str, Any] | None = None) -> None:
        import ray

        options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": True}
        if self.address is None:
            self._temp_dir = tempfile.mkdtemp(prefix="locbench-ray-")
            self._reaper = _start_reaper(self._temp_dir)
            # a local instance's workers import what this process can (e.g. a
            # plug-in given as package.module:Class from the working folder)
            path = os.pathsep.join(p for p in sys.path if p and Path(p).is_dir())
            options.update(
                address="local",
                num_cpus=self.workers,
                _temp_dir=self._temp_dir,
                runtime_env={"env_vars": {"PYTHONPATH": path}},
            )
        else:
            options["address"] = ray_address(self.address)
            if runtime_env:
                options["runtime_env"] = dict(runtime_env)
        # ray.init replaces the SIGTERM handler (its own exits without our "interrupted"
        # line); the run's handler is put back so that SIGTERM ends the run as Ctrl-C.
        main = threading.current_thread() is threading.main_thread()
        handler = signal.getsignal(signal.SIGTERM) if main else None
        try:
            ray.init(**options)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            self._remove_temp_dir()
            where = f"option --address {self.address}" if self.address else "Ray"
            raise ConfigError(f"{where}: {_first_line(exc)}") from None
        finally:
            if main and handler is not None:
                signal.signal(signal.SIGTERM, handler)
        self._owned = True

    def __exit__(self, *exc) -> None:
        if self._owned:
            import ray

            ray.shutdown()
            self._owned = False
        self._remove_temp_dir()

    def _remove_temp_dir(self) -> None:
        if self._reaper is not None:
            self._reaper.stdin.close()  # end of file: it ends what is left, removes the folder
            try:
                self._reaper.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self._reaper.kill()
            self._reaper = None
        if self._temp_dir is not None:
            shutil.rmtree(self._temp_dir, ignore_errors=True)
            self._temp_dir = None

    def _cluster(self) -> Mapping[str, float]:
        import ray

        return ray.cluster_resources()

    def gpus(self) -> int:
        return int(self._cluster().get("GPU", 0))

    def resources(self, declared: Resources) -> Resources:
        return declared

    def run(self, specs: Sequence[JobSpec]) -> list[dict]:
        import ray

        cpus = float(self._cluster().get("CPU", 1))
        slots = int(cpus // max(1, min((s.cpus for s in specs), default=1)))
        progress = Progress(len(specs), slots)
        records, todo = _submit_only_missing(specs, progress)
        modules = plugin_modules({s.spec for s in todo}) if self.address is not None else []
        if modules and self._owned:
            # Ray uploads local code with a job's runtime environment only, fixed when
            # the driver connects: connect again with it (a local instance needs none,
            # its workers have this process's path).
            ray.shutdown()
            self._init({"py_modules": modules})
            log.info("ray: plug-in code shipped to the cluster: %s", ", ".join(modules))
        task = ray.remote(_execute_on_worker)
        refs = {}
        for spec in todo:
            ref = task.options(
                num_cpus=spec.cpus,
                num_gpus=spec.gpus,
                max_retries=self.max_retries,
                retry_exceptions=False,  # a plug-in's exception is a result, not a crash
                name=spec.job_id,
            ).remote(spec.to_json())
            refs[ref] = (spec, time.time())
        pending = list(refs)
        try:
            while pending:
                # A timeout hands control back to Python every second, where a Ctrl-C
                # becomes KeyboardInterrupt; a wait blocked in Ray's core may miss it.
                ready, pending = ray.wait(pending, num_returns=1, timeout=1.0)
                for ref in ready:
                    spec, submitted = refs[ref]
                    try:
                        record = ray.get(ref)
                    except ray.exceptions.RayTaskError as exc:  # the job raised (broken data)
                        record = jobs.write_failure(spec, exc.cause or _first_line(exc))
                    except ray.exceptions.RayError as exc:  # its worker died, retries spent
                        message = _failure_message("worker failed", str(exc), spec)
                        record = jobs.write_failure(spec, message, trace=str(exc))
                    records.append(record)
                    progress.finished(record, time.time() - submitted)
        except (KeyboardInterrupt, FolderTaken):  # a taken folder stops the run: the rest too
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
        return records


def _start_reaper(folder: str) -> subprocess.Popen:
    """The watchdog of the local Ray instance in ``folder`` (:mod:`locbench.reaper`):
    in a session of its own (a terminal's signals are this process's to handle), reading
    a pipe that only this process writes, so that it sees this process end."""
    script = Path(__file__).with_name("reaper.py")
    return subprocess.Popen(
        [sys.executable, "-I", str(script), folder, str(os.getpid())],
        stdin=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        start_new_session=True,
    )


def ray_address(address: str) -> str:
    """``address`` checked before Ray is asked to join it (Ray itself retries an address
    where nothing answers for minutes): ``auto`` resolved as Ray resolves it,
    ``HOST:PORT`` reachable within seconds, ``ray://HOST:PORT`` (Ray Client) alike."""
    target = address
    if address == "auto":
        try:  # RAY_ADDRESS, then the address file of the machine's latest `ray start`
            from ray._private.services import canonicalize_bootstrap_address

            target = canonicalize_bootstrap_address("auto")
        except Exception as exc:  # noqa: BLE001 (a private helper: any failure is "none")
            raise ConfigError(f"option --address auto: {_first_line(exc)}") from None
        if target is None:
            raise ConfigError(
                "option --address auto: no Ray cluster found on this machine (no RAY_ADDRESS, "
                "no `ray start` here); give the head node as HOST:PORT"
            )
    host, sep, port = target.split("://")[-1].rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(
            f"option --address {address}: expected HOST:PORT (the head node's port, "
            "e.g. 10.0.0.1:6379), ray://HOST:PORT or auto"
        )
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=10).close()
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        raise ConfigError(
            f"option --address {address}: no Ray cluster answers at {host}:{port} ({why})"
        ) from None
    return address if address != "auto" else target


def _connected_ray() -> tuple[str | None, bool]:
    """(the GCS address ``HOST:PORT`` of the Ray this process is connected to, None
    where Ray does not tell it (a Ray Client connection); whether this process started
    that instance itself (``ray.init()`` without an address) rather than joined it)."""
    import ray

    try:
        address = ray.get_runtime_context().gcs_address
    except Exception:  # noqa: BLE001 (Ray Client: no GCS address on this side)
        address = None
    try:  # private: the node object of a started instance is its head, a joined one not
        from ray._private import worker

        started_here = bool(worker._global_node is not None and worker._global_node.head)
    except Exception:  # noqa: BLE001 (another Ray's internals: then it is not known)
        started_here = False
    return address, started_here


def _canonical(address: str) -> str:
    """``HOST:PORT`` as Ray compares addresses (this machine's loopback names become its
    IP address), or ``address`` itself where Ray cannot parse it (``ray://``)."""
    try:
        from ray._private.services import canonicalize_bootstrap_address

        return canonicalize_bootstrap_address(address) or address
    except Exception:  # noqa: BLE001 (a private helper: any failure leaves it as given)
        return address


def plugin_modules(localizer_specs: Iterable[str]) -> list[str]:
    """The module files or package folders a Ray cluster's workers need to import the
    ``module:Class`` plug-ins among ``localizer_specs``: those of plug-ins that are not
    installed (an installed package is, like locbench itself, the cluster's to have).

    Raises:
        ConfigError: a plug-in whose code cannot travel (a compiled module).
    """
    installed = {
        str(Path(sysconfig.get_paths()[key]).resolve())
        for key in ("purelib", "platlib", "stdlib", "platstdlib")
    }
    modules: list[str] = []
    for localizer in sorted(localizer_specs):
        if ":" not in localizer:
            continue  # an entry point: an installed package
        top = localizer.partition(":")[0].split(".")[0]
        if top in ("locbench", "baselines"):
            continue  # this package: the cluster has it
        found = importlib.util.find_spec(top)
        if found is None:
            continue  # the run's plan imported it; nothing to find means nothing to ship
        if found.submodule_search_locations:
            path = Path(next(iter(found.submodule_search_locations))).resolve()
        elif found.origin and found.has_location:
            path = Path(found.origin).resolve()
        else:
            continue  # built in
        if any(str(path).startswith(p + os.sep) for p in installed):
            continue
        if path.is_file() and path.suffix != ".py":
            raise ConfigError(
                f"localizer {localizer}: its module {path} is compiled and cannot be shipped "
                "to the Ray cluster; install it on every node"
            )
        if str(path) not in modules:
            modules.append(str(path))
    return modules


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


# Slurm states after which a job runs no more (sacct prints "CANCELLED by 0").
ENDED = frozenset(
    {"BOOT_FAIL", "CANCELLED", "COMPLETED", "DEADLINE", "FAILED", "NODE_FAIL", "OUT_OF_MEMORY",
     "PREEMPTED", "REVOKED", "TIMEOUT", "GONE"}
)  # fmt: skip
SUBMITTED_FILE = "submitted.json"  # in <run_dir>/.submitit: what a detached run sent


def slurm_states(job_ids: Sequence[str]) -> tuple[str, dict[str, str]]:
    """(source, {job id: state}) of Slurm jobs (``31_3``, ``45``): from ``sacct`` when
    accounting answers, else from ``squeue``, where a job no longer listed is ``GONE``.
    A job missing from the mapping is of unknown state (e.g. queued, not yet
    accounted); source ``none`` when neither command answers."""
    bases = sorted({j.split("_")[0] for j in job_ids})
    sacct = _slurm_command(["sacct", "-X", "-n", "-P", "-o", "JobID,State", "-j", ",".join(bases)])
    if sacct is not None:
        states = {}
        for line in sacct.splitlines():
            job, _, state = line.partition("|")
            if job and "[" not in job:  # a pending array's range line says nothing per task
                states[job.strip()] = state.split()[0] if state.split() else "UNKNOWN"
        missing = [j for j in job_ids if j not in states]
        if missing:  # e.g. an array task cancelled while queued: sacct lists a range
            states.update(_squeue_states(missing))
        return "sacct", states
    squeue = _squeue_states(job_ids)
    return ("squeue", squeue) if squeue is not None else ("none", {})


def _squeue_states(job_ids: Sequence[str]) -> dict[str, str] | None:
    bases = sorted({j.split("_")[0] for j in job_ids})
    squeue = _slurm_command(
        ["squeue", "-h", "-r", "-t", "all", "-o", "%i %T", "-j", ",".join(bases)],
        gone_ok=True,
    )
    if squeue is None:
        return None
    listed = dict(line.split()[:2] for line in squeue.splitlines() if len(line.split()) >= 2)
    return {j: listed.get(j, "GONE") for j in job_ids}


def _slurm_command(args: list[str], gone_ok: bool = False) -> str | None:
    """The output of a Slurm client command, or None when it does not answer."""
    try:
        out = subprocess.run(args, capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if out.returncode != 0:
        # squeue -j of jobs the controller has forgotten: they are all gone
        return "" if gone_ok and "Invalid job id" in out.stderr else None
    return out.stdout


@dataclass
class _Tracked:
    """A submitted job as the driver follows it."""

    spec: JobSpec
    job: Any  # submitit.Job
    tries: int = 0
    submitted: float = field(default_factory=time.time)
    started: float | None = None  # first seen running
    ended_polls: int = 0  # consecutive polls that found it ended without a result


@dataclass
class SlurmExecutor:
    """Slurm job arrays through submitit: one array per resource class.

    The driver waits for each job's result file; job states come from ``sacct`` when
    Slurm keeps accounting and from ``squeue`` when it does not (one log line says
    which). A job that ended without a result is submitted again (``max_retries``)
    or recorded failed; one running past ``time_min`` plus a margin is cancelled and
    recorded failed.

    Attributes:
        folder: where submitit keeps scripts, logs and results (on the shared disk).
        partition: ``--partition``.
        time_min: the time limit of one job, minutes.
        gpus_per_job: GPUs of a job that can use one (0: every job on CPUs).
        cpus_per_job: CPUs of every job (None: what the localizer declares).
        array_parallelism: at most this many jobs of an array at once.
        extra: further ``#SBATCH`` directives, ``{"account": "lab", "qos": "normal"}``.
        detach: submit and return without waiting.
        max_retries: how often a job whose process died is submitted again.
        cluster: submitit's cluster (None: Slurm; ``local`` runs jobs as local
            processes, for tests).
        deadline_s: how long a running job may take before it is recorded failed
            (None: ``time_min`` plus ``DEADLINE_MARGIN_S``).
        poll_s: seconds between two state queries.
    """

    folder: Path
    partition: str | None = None
    time_min: int = 240
    gpus_per_job: int = 0
    cpus_per_job: int | None = None
    array_parallelism: int = 64
    extra: Mapping[str, str] = field(default_factory=dict)
    detach: bool = False
    max_retries: int = 2
    cluster: str | None = "slurm"
    deadline_s: float | None = None
    poll_s: float = 3.0
    submitted: list[str] = field(default_factory=list)

    name = "slurm"
    # Slurm ends a job at its limit plus OverTimeLimit and KillWait (30 s by default)
    DEADLINE_MARGIN_S = 120.0

    def __enter__(self) -> SlurmExecutor:
        try:
            import submitit  # noqa: F401
        except ImportError:
            raise ConfigError(
                "option --executor slurm: submitit is not installed (pip install 'locbench[slurm]')"
            ) from None
        # submitit's own state checks warn on every call when accounting is off; this
        # executor asks sacct / squeue itself and says once which one answers.
        logging.getLogger("submitit").addFilter(_drop_sacct_warnings)
        return self

    def __exit__(self, *exc) -> None:
        logging.getLogger("submitit").removeFilter(_drop_sacct_warnings)

    def gpus(self) -> int:
        return self.gpus_per_job

    def resources(self, declared: Resources) -> Resources:
        cpus = self.cpus_per_job or declared.cpus
        return Resources(cpus, self.gpus_per_job if declared.gpus else 0)

    def _executor(self, resources: Resources):
        import submitit

        try:
            executor = submitit.AutoExecutor(folder=str(self.folder), cluster=self.cluster)
        except RuntimeError as exc:  # e.g. no srun: not on a Slurm cluster
            raise ConfigError(f"option --executor slurm: {exc}") from None
        parameters: dict[str, Any] = {
            "name": "locbench",
            "timeout_min": self.time_min,
            "cpus_per_task": resources.cpus,
            "slurm_array_parallelism": self.array_parallelism,
        }
        if resources.gpus:
            parameters["gpus_per_node"] = resources.gpus
        if self.partition:
            parameters["slurm_partition"] = self.partition
        if self.extra:
            parameters["slurm_additional_parameters"] = dict(self.extra)
        executor.update_parameters(**parameters)
        return executor

    def _submit_array(self, resources: Resources, group: Sequence[JobSpec]) -> list:
        """One job array of ``group`` (submitit's jobs, in the group's order)."""
        from submitit.core.utils import FailedJobError

        printed, refused = io.StringIO(), False
        try:
            with contextlib.redirect_stderr(printed):
                return self._executor(resources).map_array(
                    _execute_on_worker, [spec.to_json() for spec in group]
                )
        except FailedJobError:
            refused = True  # submitit printed sbatch's refusal: the run's error says it once
            raise
        finally:
            if not refused:
                sys.stderr.write(printed.getvalue())

    def _remove_new_files(self, kept: set[Path] | None) -> None:
        """Remove what submitit wrote into ``folder`` besides ``kept`` (None: the folder
        did not exist, it goes too)."""
        if not self.folder.is_dir():
            return
        if kept is None:
            shutil.rmtree(self.folder, ignore_errors=True)
            return
        for path in set(self.folder.iterdir()) - kept:
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)

    def run(self, specs: Sequence[JobSpec]) -> list[dict]:
        from submitit.core.utils import FailedJobError

        progress = Progress(len(specs), len(specs))
        records, todo = _submit_only_missing(specs, progress)
        classes: dict[Resources, list[JobSpec]] = {}
        for spec in todo:
            classes.setdefault(Resources(spec.cpus, spec.gpus), []).append(spec)
        submitted: list[_Tracked] = []
        kept = set(self.folder.iterdir()) if self.folder.is_dir() else None
        for resources, group in classes.items():
            try:
                array = self._submit_array(resources, group)
            except BaseException as exc:
                # a failed start leaves the folder as it was: no job of it queued, none
                # of submitit's scripts or pickles left
                self._cancel(submitted)
                self._remove_new_files(kept)
                if isinstance(exc, FailedJobError):  # sbatch refused (no controller, ...)
                    raise ConfigError(f"option --executor slurm: {_last_line(str(exc))}") from None
                raise
            submitted += [_Tracked(spec, job) for spec, job in zip(group, array, strict=True)]
            log.info(
                "submitted %d job(s) with %d CPU(s), %d GPU(s) each as Slurm array %s",
                len(group),
                resources.cpus,
                resources.gpus,
                array[0].job_id.split("_")[0] if array else "-",
            )
        self.submitted = [t.job.job_id for t in submitted]
        if specs:
            store.write_json(
                self.folder / SUBMITTED_FILE,
                {"jobs": [{"job_id": t.spec.job_id, "slurm_id": t.job.job_id} for t in submitted]},
            )
        if self.detach:
            log.info(
                "detached: `locbench report %s` writes the tables once the jobs finished",
                specs[0].run_dir if specs else ".",
            )
            return []
        return records + self._wait(submitted, progress)

    def _states(self, waiting: list[_Tracked]) -> tuple[str, dict[str, str]]:
        if self.cluster != "slurm":  # submitit's local processes: it knows their state
            return "submitit", {
                t.job.job_id: ("COMPLETED" if t.job.done() else "RUNNING") for t in waiting
            }
        return slurm_states([t.job.job_id for t in waiting])

    def _deadline_s(self) -> float:
        if self.deadline_s is not None:
            return self.deadline_s
        return 60.0 * self.time_min + self.DEADLINE_MARGIN_S

    def _wait(self, submitted: list[_Tracked], progress: Progress) -> list[dict]:
        records, waiting = [], list(submitted)
        source, next_poll = None, 0.0
        try:
            while waiting:
                now = time.time()
                states = None
                if now >= next_poll:
                    polled, states = self._states(waiting)
                    next_poll = now + self.poll_s
                    if polled != source:
                        source = polled
                        log.info("slurm: job states from %s", _SOURCES.get(source, source))
                still = []
                for tracked in waiting:
                    record, again = self._check(tracked, states, source, now)
                    if record is not None:
                        records.append(record)
                        progress.finished(record)
                    else:
                        still.append(again or tracked)
                waiting = still
                if waiting:
                    time.sleep(1.0)
        except (KeyboardInterrupt, FolderTaken):  # a taken folder stops the run: the rest too
            self._cancel(waiting)
            raise
        return records

    def _check(
        self, tracked: _Tracked, states: Mapping[str, str] | None, source: str | None, now: float
    ) -> tuple[dict | None, _Tracked | None]:
        """(the record of a job that is over, or a resubmitted job to follow, or neither)."""
        spec, job = tracked.spec, tracked.job
        if job.paths.result_pickle.exists():
            try:
                return job.result(), None
            except Exception as exc:  # noqa: BLE001 (anything the job raised)
                message = _failure_message("job raised", str(exc), spec)
                return jobs.write_failure(spec, message, trace=str(exc)), None
        if states is not None:
            state = states.get(job.job_id)
            if state in ("RUNNING", "COMPLETING") and tracked.started is None:
                tracked.started = now
            if source == "none" and tracked.started is None:
                tracked.started = tracked.submitted  # no state known: the clock runs from now
            # twice in a row: a result written as the job ends may show up a poll late
            tracked.ended_polls = tracked.ended_polls + 1 if state in ENDED else 0
            if tracked.ended_polls >= 2:
                return self._dead(tracked, f"ended {state} without a result")
        if tracked.started is not None and now - tracked.started > self._deadline_s():
            self._cancel([tracked])
            limit = (
                f"--time-limit {self.time_min} min + {self.DEADLINE_MARGIN_S:.0f} s"
                if self.deadline_s is None
                else f"{self.deadline_s:g} s"
            )
            text = job.stderr() or ""
            message = _failure_message(
                f"Slurm job {job.job_id} gave no result within {limit}; cancelled", text, spec
            )
            return jobs.write_failure(spec, message, trace=text or message), None
        return None, None

    def _dead(self, tracked: _Tracked, what: str) -> tuple[dict | None, _Tracked | None]:
        spec, job = tracked.spec, tracked.job
        text = job.stderr() or ""
        if tracked.tries < self.max_retries:
            log.warning("job %s (Slurm %s) %s; submitting it again", spec.job_id, job.job_id, what)
            again = self._executor(Resources(spec.cpus, spec.gpus)).submit(
                _execute_on_worker, spec.to_json()
            )
            return None, _Tracked(spec, again, tracked.tries + 1)
        headline = f"worker failed: Slurm job {job.job_id} {what}"
        trace = f"{headline}\nits stderr ({job.paths.stderr}):\n{text}"
        return jobs.write_failure(spec, _failure_message(headline, text, spec), trace=trace), None

    def _cancel(self, tracked: Sequence[_Tracked]) -> None:
        if not tracked:
            return
        if self.cluster != "slurm":
            for t in tracked:
                t.job.cancel(check=False)
            return
        subprocess.call(["scancel", *(t.job.job_id for t in tracked)])


_SOURCES = {
    "sacct": "sacct",
    "squeue": "squeue (sacct does not answer: accounting is off)",
    "none": "nowhere (neither sacct nor squeue answers); each job ends at its deadline",
}


def _drop_sacct_warnings(record: logging.LogRecord) -> bool:
    return "Bypassing sacct error" not in record.getMessage()


def detached_status(run_dir: Path) -> str | None:
    """One line on the jobs a detached Slurm run submitted that have no result yet
    (``locbench report`` prints it), or None when every one has a result."""
    path = Path(run_dir) / ".submitit" / SUBMITTED_FILE
    if not path.is_file():
        return None
    submitted = store.read_json(path).get("jobs", [])
    missing = [
        j for j in submitted if store.read_job(store.job_dir(Path(run_dir), j["job_id"])) is None
    ]
    if not missing:
        return None
    source, states = slurm_states([j["slurm_id"] for j in missing])
    counts: dict[str, int] = {}
    for job in missing:
        state = states.get(job["slurm_id"], "PENDING" if source == "sacct" else "UNKNOWN")
        word = {"PENDING": "pending", "RUNNING": "running", "COMPLETING": "running"}.get(
            state, "ended without a result" if state in ENDED else "of unknown state"
        )
        counts[word] = counts.get(word, 0) + 1
    detail = ", ".join(f"{n} {word}" for word, n in sorted(counts.items()))
    return (
        f"{len(missing)} of {len(submitted)} submitted Slurm job(s) have no result yet "
        f"({detail}); the table shows the finished ones"
    )


def make_executor(name: str, options: Mapping[str, Any], run_dir: Path) -> Executor:
    """The executor named by ``--executor`` with its options.

    Args:
        name: ``serial``, ``ray`` or ``slurm``.
        options: ``address``, ``workers``, ``max_retries`` (ray); ``partition``,
            ``time_min``, ``gpus_per_job``, ``cpus_per_job``, ``array_parallelism``,
            ``extra``, ``detach``, ``max_retries`` (slurm).
        run_dir: the run folder (submitit's files go into ``<run_dir>/.submitit``).
    """
    options = {k: v for k, v in options.items() if v is not None}
    if name == "serial":
        return SerialExecutor()
    if name == "ray":
        known = {"address", "workers", "max_retries"}
        return RayExecutor(**{k: v for k, v in options.items() if k in known})
    if name == "slurm":
        known = {"partition", "time_min", "gpus_per_job", "cpus_per_job", "array_parallelism",
                 "extra", "detach", "max_retries", "cluster"}  # fmt: skip
        return SlurmExecutor(
            folder=Path(run_dir).resolve() / ".submitit",
            **{k: v for k, v in options.items() if k in known},
        )
    raise LocbenchError(f"option --executor {name}: expected one of {', '.join(EXECUTORS)}")

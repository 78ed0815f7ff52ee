"""Where jobs run: in this process, as Ray tasks, or as Slurm job arrays (submitit).

An executor runs a list of :class:`~locbench.jobs.JobSpec` through
:func:`locbench.jobs.execute` and returns the records it got back; the run
folder's aggregate files are written afterwards from the job folders alone
(:mod:`locbench.aggregate`), so a job that finished before a Ctrl-C, a crash or a
``--detach`` is never lost. No scheduling happens here beyond what the engines
do: Ray places tasks by their ``num_cpus`` / ``num_gpus`` and retries tasks whose
worker died; Slurm runs one array per resource class.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from locbench import jobs
from locbench.errors import ConfigError, LocbenchError
from locbench.jobs import JobSpec
from locbench.localizer import Resources

log = logging.getLogger(__name__)

EXECUTORS = ("serial", "ray", "slurm")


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
                f"median {metrics['median_translation_m']:.3g} m, "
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
    localizer declares (as under Ray, so that both compute the same numbers)."""

    name = "serial"

    def __enter__(self) -> SerialExecutor:
        return self

    def __exit__(self, *exc) -> None:
        return None

    def gpus(self) -> int:
        """GPUs this executor can give jobs: this machine's, if torch sees one."""
        from locbench.runner import resolve_device

        return 1 if resolve_device("auto") == "cuda" else 0

    def resources(self, declared: Resources) -> Resources:
        return Resources(declared.cpus, min(declared.gpus, 1))

    def run(self, specs: Sequence[JobSpec]) -> list[dict]:
        progress = Progress(len(specs))
        records = []
        for spec in specs:
            t0 = time.time()
            record = jobs.execute(spec)
            records.append(record)
            progress.finished(record, time.time() - t0)
        return records


def _execute_on_worker(spec: Mapping[str, Any]) -> dict:
    """A Ray task or Slurm array element: log like the driver, then run the job."""
    logging.basicConfig(format="locbench: %(message)s", stream=sys.stderr, level=logging.WARNING)
    for name in ("locbench", "baselines"):
        logging.getLogger(name).setLevel(logging.INFO)
    return jobs.execute(spec)


class RayExecutor:
    """Ray tasks: a local instance on this machine, or an existing cluster.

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
        self.address, self.workers, self.max_retries = address, workers, max_retries
        self._owned = False

    def __enter__(self) -> RayExecutor:
        try:
            import ray
        except ImportError:
            raise ConfigError(
                "option --executor ray: Ray is not installed (pip install 'locbench[ray]')"
            ) from None
        if not ray.is_initialized():
            options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": True}
            if self.address is None:
                options["num_cpus"] = self.workers
                # a local instance's workers import what this process can (e.g. a
                # plug-in given as package.module:Class from the working folder)
                path = os.pathsep.join(p for p in sys.path if p and Path(p).is_dir())
                options["runtime_env"] = {"env_vars": {"PYTHONPATH": path}}
            else:
                options["address"] = self.address
            try:
                ray.init(**options)
            except ConnectionError as exc:
                raise ConfigError(f"option --address {self.address}: {exc}") from None
            self._owned = True
        return self

    def __exit__(self, *exc) -> None:
        if self._owned:
            import ray

            ray.shutdown()

    def _cluster(self) -> Mapping[str, float]:
        import ray

        return ray.cluster_resources()

    def gpus(self) -> int:
        return int(self._cluster().get("GPU", 0))

    def resources(self, declared: Resources) -> Resources:
        return declared

    def run(self, specs: Sequence[JobSpec]) -> list[dict]:
        import ray

        task = ray.remote(_execute_on_worker)
        refs = {}
        for spec in specs:
            ref = task.options(
                num_cpus=spec.cpus,
                num_gpus=spec.gpus,
                max_retries=self.max_retries,
                retry_exceptions=False,  # a plug-in's exception is a result, not a crash
                name=spec.job_id,
            ).remote(spec.to_json())
            refs[ref] = (spec, time.time())
        cpus = float(self._cluster().get("CPU", 1))
        progress = Progress(len(specs), int(cpus // max(1, min(s.cpus for s in specs))))
        records, pending = [], list(refs)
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
                        record = jobs.write_failure(spec, f"worker failed: {_first_line(exc)}")
                    records.append(record)
                    progress.finished(record, time.time() - submitted)
        except KeyboardInterrupt:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
        return records


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


@dataclass
class SlurmExecutor:
    """Slurm job arrays through submitit: one array per resource class.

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
    """

    folder: Path
    partition: str | None = None
    time_min: int = 240
    gpus_per_job: int = 0
    cpus_per_job: int | None = None
    array_parallelism: int = 64
    extra: Mapping[str, str] = field(default_factory=dict)
    detach: bool = False
    max_retries: int = 1
    cluster: str | None = "slurm"
    submitted: list[str] = field(default_factory=list)

    name = "slurm"

    def __enter__(self) -> SlurmExecutor:
        try:
            import submitit  # noqa: F401
        except ImportError:
            raise ConfigError(
                "option --executor slurm: submitit is not installed (pip install 'locbench[slurm]')"
            ) from None
        return self

    def __exit__(self, *exc) -> None:
        return None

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

    def run(self, specs: Sequence[JobSpec]) -> list[dict]:
        classes: dict[Resources, list[JobSpec]] = {}
        for spec in specs:
            classes.setdefault(Resources(spec.cpus, spec.gpus), []).append(spec)
        submitted = []
        for resources, group in classes.items():
            array = self._executor(resources).map_array(
                _execute_on_worker, [spec.to_json() for spec in group]
            )
            submitted += list(zip(group, array, [0] * len(group), strict=True))
            log.info(
                "submitted %d job(s) with %d CPU(s), %d GPU(s) each as Slurm array %s",
                len(group),
                resources.cpus,
                resources.gpus,
                array[0].job_id.split("_")[0] if array else "-",
            )
        self.submitted = [job.job_id for _, job, _ in submitted]
        if self.detach:
            log.info(
                "detached: `locbench report %s` writes the tables once the jobs finished",
                specs[0].run_dir if specs else ".",
            )
            return []
        return self._wait(submitted)

    def _wait(self, submitted: list) -> list[dict]:
        from submitit.core.utils import UncompletedJobError

        progress = Progress(len(submitted), len(submitted))
        records, waiting = [], list(submitted)
        try:
            while waiting:
                still = []
                for spec, job, tries in waiting:
                    if not job.done():
                        still.append((spec, job, tries))
                        continue
                    try:
                        record = job.result()
                    except UncompletedJobError as exc:  # the job's process died
                        if tries < self.max_retries:
                            log.warning("job %s died (%s); submitting it again", spec.job_id, exc)
                            again = self._executor(Resources(spec.cpus, spec.gpus)).submit(
                                _execute_on_worker, spec.to_json()
                            )
                            still.append((spec, again, tries + 1))
                            continue
                        record = jobs.write_failure(spec, f"worker failed: {_first_line(exc)}")
                    except Exception as exc:  # noqa: BLE001 (anything the job raised)
                        record = jobs.write_failure(spec, exc)
                    records.append(record)
                    progress.finished(record)
                waiting = still
                if waiting:
                    time.sleep(1.0)
        except KeyboardInterrupt:
            for _, job, _ in waiting:
                job.cancel(check=False)
            raise
        return records


def make_executor(name: str, options: Mapping[str, Any], run_dir: Path):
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

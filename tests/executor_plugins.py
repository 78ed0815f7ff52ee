"""Test localizers for the executors (loaded as ``executor_plugins:Name``): they record
where they ran, raise, or kill their own worker process; and the base of the tests'
own executors (:class:`CpuSerialExecutor`)."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from locbench import Localizer, Prediction
from locbench.executors import SerialExecutor


class CpuSerialExecutor(SerialExecutor):
    """The serial executor offering no GPU whatever this machine has, so that a test's
    jobs are the same everywhere; a test's executor overrides ``run`` (to record its
    calls, or to fail where a real engine can)."""

    name = "cpu-serial"

    def gpus(self) -> int:
        return 0


class ScriptedExecutor(CpuSerialExecutor):
    """The tests' stand-in executor: notes every ``run`` call (``calls``: the (run folder,
    job id) of its specs) and every ``with`` (``entered``); with ``fail``, it runs the jobs
    of the first ``folders_first`` run folders of a call and then raises ``fail`` (a start
    that fails before any job, or an interrupt after some)."""

    name = "scripted"

    def __init__(self, fail: BaseException | None = None, folders_first: int = 0):
        self.fail, self.folders_first = fail, folders_first
        self.calls: list[list[tuple[str, str]]] = []
        self.entered = 0

    def __enter__(self):
        self.entered += 1
        return self

    def run(self, specs):
        self.calls.append([(s.run_dir, s.job_id) for s in specs])
        if self.fail is None:
            return super().run(specs)
        folders = list(dict.fromkeys(s.run_dir for s in specs))[: self.folders_first]
        if folders:
            super().run([s for s in specs if s.run_dir in folders])
        raise self.fail


class _Constant(Localizer):
    # trace_dir: where the plug-ins leave their traces (an option, so that it reaches
    # workers whose environment was fixed before the test started); seed k sleeps
    # sleep_s + k * stagger_s, so that the seeds finish at distinct moments; with
    # hold_file, localize leaves held-<seed> in trace_dir and waits until that file
    # exists (a job held until a test lets it go, however slow the machine)
    default_conf = {"sleep_s": 0.0, "stagger_s": 0.0, "trace_dir": "", "hold_file": ""}

    def _trace_dir(self) -> Path:
        return Path(self.conf["trace_dir"])

    def fit(self, train, workdir):
        self.pose = train[0][0].cam_from_world

    def localize(self, sequence):
        time.sleep(float(self.conf["sleep_s"]) + self.context.seed * float(self.conf["stagger_s"]))
        if self.conf["hold_file"]:
            (self._trace_dir() / f"held-{self.context.seed}").write_text("x")
            deadline = time.time() + 300
            while not Path(self.conf["hold_file"]).exists():
                if time.time() > deadline:
                    raise RuntimeError(f"{self.conf['hold_file']} never appeared")
                time.sleep(0.2)
        return [Prediction(self.pose) for _ in sequence]


class GpuRecorderLocalizer(_Constant):
    """Records the GPU Ray gave it (CUDA_VISIBLE_DEVICES) and when it held it."""

    description = "records CUDA_VISIBLE_DEVICES (test plug-in)"
    uses_gpu = True

    def localize(self, sequence):
        start = time.time()
        out = super().localize(sequence)
        trace = {
            "seed": self.context.seed,
            "device": self.context.device,
            "cuda_visible_devices": os.environ.get("CUDA_VISIBLE_DEVICES"),
            "start": start,
            "end": time.time(),
        }
        (self._trace_dir() / f"gpu-{self.context.seed}.json").write_text(json.dumps(trace))
        return out


class RaisingLocalizer(_Constant):
    """Raises an ordinary exception on seed 1 (not JobFailed: a plug-in's bug)."""

    description = "raises on seed 1 (test plug-in)"

    def fit(self, train, workdir):
        if self.context.seed == 1:
            raise RuntimeError("a plug-in bug on seed 1")
        super().fit(train, workdir)


class DyingLocalizer(_Constant):
    """Kills its own worker process on seed 1, the first time only (a marker file
    remembers it), or every time with ``always``."""

    description = "kills its worker once (test plug-in)"
    default_conf = {**_Constant.default_conf, "always": False}

    def fit(self, train, workdir):
        marker = self._trace_dir() / f"died-{self.context.seed}"
        if self.context.seed == 1 and (self.conf["always"] or not marker.exists()):
            marker.write_text("x")
            os._exit(3)
        super().fit(train, workdir)


class RayRecorderLocalizer(_Constant):
    """Records the Ray node and cluster (GCS address) its task ran on."""

    description = "records its Ray node (test plug-in)"

    def localize(self, sequence):
        import ray

        out = super().localize(sequence)
        context = ray.get_runtime_context()
        trace = {"node": context.get_node_id(), "gcs_address": context.gcs_address}
        (self._trace_dir() / f"ray-{self.context.seed}.json").write_text(json.dumps(trace))
        return out

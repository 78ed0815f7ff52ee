"""What a job writes as its record (job.json): the fields of a finished and of a failed job,
one constructor for both (locbench.records.JobRecord.new)."""

import json
import os
from dataclasses import replace as dataclasses_replace

from locbench import __version__
from locbench.runner import RunConfig, run

# every job record has these; a finished one also its fit's facts and when it finished
COMMON = {"job_id", "dataset", "scene", "localizer", "seed", "spec", "preset", "conf",
          "identity", "device", "locbench_version", "fit_s", "localize_s", "status", "message",
          "queries", "predictions_sha256", "units", "metres_per_unit"}  # fmt: skip


def _job_json(run_dir, record):
    return json.loads((run_dir / "jobs" / record["job_id"] / "job.json").read_text())


def test_a_finished_and_a_failed_job_record_their_fields(cambridge_scene, tmp_path):
    result = run(
        RunConfig(
            dataset="cambridge",
            root=cambridge_scene.root,
            localizers=("mean-pose", "plugins:FirstPoseLocalizer"),
            overrides={"plugins:FirstPoseLocalizer": {"job_fails": True}},
            out=tmp_path / "run",
            workdir=tmp_path / "cache",
            device="cpu",
        )
    )
    done, failed = (_job_json(result.run_dir, r) for r in result.records)
    assert set(done) == COMMON | {"key", "fit_cached", "model_dir", "runtime_info", "finished"}
    assert done["status"] == "done" and done["message"] == "" and done["queries"] == 4
    assert done["device"] == "cpu" and done["locbench_version"] == __version__
    assert done["identity"].startswith("class ") and done["fit_s"] >= 0
    # failed in fit: it keeps what it found (its key), not what it never reached
    assert set(failed) == COMMON | {"key", "runtime_info"}
    assert failed["status"] == "failed" and "too few matches" in failed["message"]
    assert failed["queries"] == 0 and failed["fit_s"] == 0.0 and failed["localize_s"] == 0.0


def test_capping_threads_after_numba_started_its_pool_lets_numba_compile_again():
    """A job caps numba to its CPUs; once numba's pool runs, a changed NUMBA_NUM_THREADS
    makes every later compile in the process fail (jobs of other sizes in one process)."""
    import subprocess
    import sys

    script = (
        "import numba, numpy as np\n"
        "from locbench.jobs import cap_threads\n"
        "f = numba.njit(parallel=True)(lambda x: x.sum())\n"
        "f(np.ones(10))  # the pool starts\n"
        "cap_threads(1)\n"
        "g = numba.njit(lambda x: x + 1)\n"
        "print(g(1), numba.get_num_threads())\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_NUM_THREADS"}
    env["NUMBA_NUM_THREADS"] = "2"
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["2", "1"]  # compiled, and the pool capped to the job's CPU


def test_a_change_of_scale_redoes_the_job_and_is_recorded(tmp_path, capsys):
    """A COLMAP scene's metres_per_unit is in the job's key and record: a finished job
    scored at another scale is never reused, and a run folder keeps one scale per scene."""
    from colmapdata import write_colmap_project
    from runfolders import assert_one_error, call

    from locbench import jobs
    from locbench.runner import Runner
    from locbench.testing import tiny_scene

    project = write_colmap_project(tiny_scene(tmp_path / "Cambridge"), tmp_path / "c" / "Toy")
    config = RunConfig(
        dataset="colmap",
        root=tmp_path / "c",
        localizers=("mean-pose",),
        out=tmp_path / "run",
        workdir=tmp_path / "cache",
        device="cpu",
    )
    jobs._SCENE_MEMO.clear()  # scenes are memoized per process; each run here edits one
    (first,) = run(config).records
    before = _job_json(config.out, first)
    assert (before["units"], before["metres_per_unit"]) == ("u", 1.0)
    manifest = json.loads((config.out / "run.json").read_text())
    assert manifest["units"] == {"Toy": "u"} and manifest["metres_per_unit"] == {"Toy": 1.0}

    (project / "locbench_scene.json").write_text('{"metres_per_unit": 4}')
    jobs._SCENE_MEMO.clear()
    # the run folder scored Toy in model units: a table never mixes scales
    code, _, err = call(
        capsys, "compare", "--dataset", "colmap", "--root", tmp_path / "c",
        "--localizers", "mean-pose", "--out", config.out, "--workdir", tmp_path / "cache",
    )  # fmt: skip
    assert_one_error(code, err, f"option --out {config.out}", "model units", "one scale per")
    # the job itself, asked directly, is redone rather than reused
    jobs._SCENE_MEMO.clear()
    (spec,) = Runner(config).plan()
    assert jobs.finished_record(spec) is None
    redone = jobs.execute(spec)
    after = _job_json(config.out, redone)
    assert "reused" not in redone and after["key"] != before["key"]
    assert (after["units"], after["metres_per_unit"]) == ("m", 4.0)
    assert redone["metrics"]["median_translation_m"] == 4 * first["metrics"]["median_translation_m"]
    assert redone["metrics"]["median_rotation_deg"] == first["metrics"]["median_rotation_deg"]
    assert jobs.finished_record(spec)["reused"]  # the same scale again: reused

    jobs._SCENE_MEMO.clear()
    scaled = run(dataclasses_replace(config, out=tmp_path / "scaled"))
    manifest = json.loads((tmp_path / "scaled" / "run.json").read_text())
    assert manifest["units"] == {"Toy": "m"} and manifest["metres_per_unit"] == {"Toy": 4.0}
    assert manifest["scored_on"]["Toy"]["metres_per_unit"] == 4.0
    assert (
        scaled.records[0]["metrics"]["median_translation_m"]
        == (redone["metrics"]["median_translation_m"])
    )

"""A study's running (locbench/studies/running.py) and what its study.json records of it."""

import time

import pytest
from executor_plugins import ScriptedExecutor
from snapshots import snapshot

from locbench import store
from locbench.machine import resolve_device
from locbench.studies.configuration import StudyContext
from locbench.studies.output import readme_header, write_study


def test_study_json_records_the_device_resolved_as_run_json_does(tmp_path):
    context = StudyContext(out=tmp_path / "study", workdir=tmp_path / "cache", device="auto")
    write_study(context, "probe", {}, started=time.time(), readme="# probe\n", tables={},
                plots={}, variants={"v": "runs/v"}, results=[])  # fmt: skip
    manifest = store.read_json(tmp_path / "study" / "study.json")
    assert manifest["device"] == resolve_device("auto") != "auto"
    assert manifest["machine"]["device"] == manifest["device"]


def test_the_readme_header_names_the_device_study_json_records(tmp_path):
    context = StudyContext(out=tmp_path / "study", workdir=tmp_path / "cache", device="auto")
    header = readme_header("Study: probe", "A probe.", context, [])
    assert f"device {resolve_device('auto')};" in header and "device auto" not in header


def test_a_failed_study_leaves_the_variants_it_did_not_touch_as_they_were(
    cambridge_scene, tmp_path
):
    from locbench.runner import RunConfig, Runner
    from locbench.studies.running import run_variants

    context = StudyContext(out=tmp_path / "study", workdir=tmp_path / "cache", device="cpu")

    def runner(label):
        return Runner(
            RunConfig(
                dataset="cambridge",
                root=cambridge_scene.root,
                localizers=("mean-pose",),
                seeds=(0,),
                device="cpu",
                out=context.out / "runs" / label,
                workdir=context.workdir,
            )  # fmt: skip
        )

    run_variants(context, [runner("done")])  # an earlier study run finished this variant
    done = snapshot(context.out / "runs" / "done")
    failing = StudyContext(
        **{**vars(context), "executor": ScriptedExecutor(fail=KeyboardInterrupt(), folders_first=1)}
    )
    with pytest.raises(KeyboardInterrupt):
        run_variants(failing, [runner("touched"), runner("done"), runner("new")])
    assert (context.out / "runs" / "touched" / "run.json").is_file()  # its job is counted
    assert snapshot(context.out / "runs" / "done") == done
    assert not (context.out / "runs" / "new").exists()

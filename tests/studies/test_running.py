"""A study's running (locbench/studies/running.py) and what its study.json records of it."""

import time

from locbench import store
from locbench.machine import resolve_device
from locbench.studies.configuration import StudyContext
from locbench.studies.output import write_study


def test_study_json_records_the_device_resolved_as_run_json_does(tmp_path):
    context = StudyContext(out=tmp_path / "study", workdir=tmp_path / "cache", device="auto")
    write_study(context, "probe", {}, started=time.time(), readme="# probe\n", tables={},
                plots={}, variants={"v": "runs/v"}, results=[])  # fmt: skip
    manifest = store.read_json(tmp_path / "study" / "study.json")
    assert manifest["device"] == resolve_device("auto") != "auto"
    assert manifest["machine"]["device"] == manifest["device"]

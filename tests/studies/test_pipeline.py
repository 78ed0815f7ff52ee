"""The one driver of the studies: the declared steps in order, then the study folder."""

from __future__ import annotations

import json

from locbench.studies import pipeline
from locbench.studies.configuration import StudyContext


def test_the_driver_runs_the_steps_in_order_and_writes_the_folder(tmp_path, monkeypatch):
    calls = []
    plan = pipeline.Variants(
        (pipeline.Variant("a", ("w-c",), ("x",)), pipeline.Variant("b", ("w-c",), ("x",)))
    )

    def run_variants(context, variants, scene_conf):
        calls.append(("run", [v.label for v in variants.variants], scene_conf))
        return []  # no jobs: the folder is still complete

    monkeypatch.setattr(pipeline, "run_variants", run_variants)

    def step(name, result):
        def call(*args):
            calls.append((name, *args))
            return result

        return call

    tables = pipeline.Tables({"table.md": "| t |\n", "table.csv": "t\n"}, {})
    steps = pipeline.Pipeline(
        check=step("check", None),
        variants=step("variants", plan),
        measure=step("measure", "measured"),
        tables=step("tables", tables),
        findings=step("findings", ["a finding"]),
        readme=step("readme", "# readme\n"),
        facts=step("facts", {"more": 1}),
    )
    conf = {"scene": {"width": 8}}
    context = StudyContext(out=tmp_path / "study", workdir=tmp_path / "cache", seeds=(0,))
    readme = pipeline.run("toy", steps, conf, context)
    assert [c[0] for c in calls] == [
        "check", "variants", "run", "measure", "tables", "findings", "readme", "facts"
    ]  # fmt: skip
    assert calls[2] == ("run", ["a", "b"], {"width": 8})
    assert calls[3] == ("measure", conf, context, [])
    assert calls[6] == ("readme", "measured", tables, ["a finding"])
    assert readme == tmp_path / "study" / "README.md" and readme.read_text() == "# readme\n"
    assert (tmp_path / "study" / "table.md").read_text() == "| t |\n"
    manifest = json.loads((tmp_path / "study" / "study.json").read_text())
    assert manifest["study"] == "toy" and manifest["findings"] == ["a finding"]
    assert manifest["variants"] == {"a": "runs/a", "b": "runs/b"} and manifest["more"] == 1

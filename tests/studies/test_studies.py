"""Each study end to end on its miniature preset (tiny world, a few frames, one epoch).

Each study runs once per session (the ``miniature_study`` fixture, tests/studies/conftest.py),
in one model cache, so a model fitted for one study with the same scene and options is
reused by the next, as it is for users.
"""

from __future__ import annotations

import json
import logging
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from runfolders import call

from locbench.config import parse_assignments, thaw
from locbench.errors import ConfigError
from locbench.runner import setup_localizers
from locbench.studies import STUDIES, load_study, run_study
from locbench.studies.configuration import options_for, resolve_conf
from locbench.studies.delta import jitter_m

STUDIES_PAGE = Path(__file__).parents[2] / "docs" / "studies.md"


def test_delta_sweep(miniature_study):
    study = miniature_study("delta")
    text = (study / "README.md").read_text()
    numbers = pd.read_csv(study / "table.csv")
    assert sorted(numbers["delta"]) == [0.0, 2e-4, 2e-2]
    assert np.isfinite(numbers["median_translation_m"]).all() and (numbers["jitter_m"] >= 0).all()
    assert "0.0002" in text
    assert "plots/delta_sweep.png" in text
    # every δ judged against δ = 0 by the paired rule
    for delta in ("0.0002", "0.02"):
        line = next(x for x in text.splitlines() if f"δ = {delta} against δ = 0:" in x)
        assert "paired 95% interval of the difference" in line
        assert "family-wise 5%, Holm over 2 comparisons, p " in line  # δ = 0.0002, 0.02
    assert "The family of this study's findings (2 comparisons: each other δ against" in text
    # one localizer a row: neither bold nor ≈ can mark it, and the note says neither
    table = (study / "table.md").read_text()
    assert "**" not in table and "≈" not in table
    assert "Bold:" not in text and "Average:" not in text


def test_seq_length(miniature_study):
    study = miniature_study("seq-length")
    text = (study / "README.md").read_text()
    numbers = pd.read_csv(study / "table.csv")
    assert set(numbers["window"]) == {2, 4} and set(numbers["localizer"]) == {"lstm", "lstm-reg"}
    assert set(numbers["test_windows"]) == {"sliding", "blocks"}
    for variant, windows in (("T4", "sliding"), ("T4-blocks", "blocks")):
        conf = json.loads((study / "runs" / variant / "run.json").read_text())
        lstm = conf["localizers"]["lstm"]["conf"]
        assert lstm["window"] == 4 and lstm["test_windows"] == windows
        assert lstm["train"]["windows_per_epoch"] == 4  # the same for every T
    assert "trajectories_by_window.png" in text and "errors_by_window.png" in text
    assert "- lstm: lowest median translation error at T = " in text
    assert "against the paper's T = 2" in text  # the miniature has no T = 3: its first T
    assert "T = 4 " in text.split("against the paper's T = 2")[1].splitlines()[0]
    for window in (2, 4):  # each T's blocks against its sliding windows, by the paired rule
        line = next(
            line
            for line in text.splitlines()
            if line.startswith(f"- T = {window}, lstm, blocks of T frames against sliding")
        )
        assert "paired rule" in line and "Holm over 6 comparisons" in line
    # per LSTM T = 4 against T = 2, and per T and LSTM blocks against sliding: 2 + 4
    assert "(6 comparisons: per LSTM, each T against T = 2 (2); per T and LSTM" in text


def test_seq_length_cells_are_marked_as_each_variants_own_table(miniature_study):
    study = miniature_study("seq-length")
    lines = (study / "table.md").read_text().splitlines()
    header, *rows = [[c.strip() for c in line.strip("|").split("|")] for line in lines]
    marks = set()
    for cells in [dict(zip(header, row, strict=True)) for row in rows[1:]]:  # past the rule
        variant = f"T{cells['T']}" + ("-blocks" if cells["test windows"] == "blocks" else "")
        own = pd.read_csv(study / "runs" / variant / "table.csv").fillna({"mark": ""})
        own = own[own["scene"] != "Average"].set_index("localizer")["mark"]
        for localizer in ("lstm", "lstm-reg"):
            cell = cells[localizer]
            shown = "best" if cell.startswith("**") else "within_noise" if "≈" in cell else ""
            assert shown == own[localizer], (variant, localizer, cell)
            marks.add(shown)
    assert "best" in marks  # before: the study's cells were never marked
    assert "Bold: the row's lowest" in (study / "README.md").read_text()
    assert "Average:" not in (study / "README.md").read_text()  # the table has no Average row


def test_occlusion_shades_the_occluded_frames_and_exports_gates(miniature_study):
    study = miniature_study("occlusion")
    text = (study / "README.md").read_text()
    manifest = json.loads((study / "study.json").read_text())
    occluded = [f for frames in manifest["occluded_frames"].values() for f in frames]
    assert len(occluded) == 2  # occluder_frames of the miniature preset, one test walk
    split = pd.read_csv(study / "table.csv")
    assert list(split["Localizer"]) == ["posenet", "lstm", "retrieval", "lstm (blocks)"]
    blocks = study / "runs" / "occluded-blocks" / "run.json"
    assert json.loads(blocks.read_text())["localizers"]["lstm"]["conf"]["test_windows"] == "blocks"
    assert "occlusion_timeline.png" in text and "input gate" in text
    assert "lstm, blocks of T frames against sliding windows (same fits)" in text
    assert "paired rule" in text.split("blocks of T frames against sliding windows")[1]
    assert "Holm over 1 comparison," in text and "(1 comparison: per LSTM, blocks" in text
    jobs = study / "runs" / "occluded" / "jobs"
    lstm = pd.read_csv(next(jobs.glob("*__lstm__seed0")) / "predictions.csv")
    gates = [json.loads(info)["input_gate_median"] for info in lstm["info"]]
    assert all(0.0 <= g <= 1.0 for g in gates)


def test_fov_one_table_per_world_with_an_average_row_and_the_papers_tables(miniature_study):
    # posenet and lstm-reg: the two columns with published twins (Tables 3 and 4); the
    # miniature's retrieval column has none and adds nothing that this test checks
    study = miniature_study("fov")  # --reference paper --set localizers=[posenet,lstm-reg]
    text = (study / "README.md").read_text()
    assert "### urban-canyon" in text and "### indoor" in text
    assert text.count("| Average") == 2 and "Fisheye 180°" in text and "Perspective 90°" in text
    assert "## Findings" in text and "paired rule" in text
    # two lenses: per world and localizer one comparison, the runner-up is the other lens
    assert "Holm over 4 comparisons" in text and "how many is data-dependent" in text
    summary = pd.read_csv(study / "table.csv")
    assert "difference_rotation_low_deg" in summary.columns
    assert set(summary["scene"]) >= {"indoor-fisheye-180", "urban-canyon-perspective-90"}
    # Tables 3 and 4 beside the measured cells, matched by world and lens, next to the twin.
    urban, indoor = (
        text.split(f"### {world}")[1].split("###")[0] for world in ("urban-canyon", "indoor")
    )
    header = urban.splitlines()[2]
    assert header.index("| posenet") < header.index("PoseNet (published: FishNet)")
    assert header.index("PoseNet (published: FishNet)") < header.index("lstm-reg")
    perspective = next(line for line in urban.splitlines() if "Perspective 90°" in line)
    assert "1.26m, 6.85°" in perspective  # Table 3, PoseNet, Perspective
    assert "0.28m, 3.10°" in next(line for line in indoor.splitlines() if "Fisheye 180°" in line)
    assert "not the paper's renders" in urban  # the synthetic remark stays
    assert "## Published numbers" in text and "Table 3 (synthetic Urban Canyon)" in text
    published = summary[summary["status"] == "published"]
    assert "PoseNet (published: FishNet)" in set(published["localizer"])
    manifest = json.loads((study / "study.json").read_text())
    assert manifest["reference"] == "paper"
    variant = (study / "runs" / "all" / "table.md").read_text()
    assert "PoseNet (published: FishNet)" in variant  # the variant's own report too


def test_reference_is_refused_by_studies_without_published_numbers(tmp_path):
    with pytest.raises(ConfigError, match="--reference"):
        run_study("delta", {}, {"out": tmp_path, "workdir": tmp_path, "reference": "paper"})


def test_study_options_are_checked():
    study = load_study("fov")
    conf, options = resolve_conf(
        study.default_conf,
        study.presets,
        "full",
        {"cameras": ["fisheye-180"], "lstm": {"window": 4}},
    )
    assert list(conf["cameras"]) == ["fisheye-180"] and options == {"lstm": {"window": 4}}
    with pytest.raises(ConfigError, match="preset"):
        resolve_conf(study.default_conf, study.presets, "huge", {})
    with pytest.raises(ConfigError, match="cameras"):
        resolve_conf(study.default_conf, study.presets, "full", {"cameras": "fisheye-180"})
    # options for a localizer the variant does not run are left out, shared keys kept
    assert options_for({"lstm": {"window": 4}, "seed_x": 1}, ["posenet"]) == {"seed_x": 1}
    assert set(STUDIES) == {"fov", "seq-length", "occlusion", "delta"}


def test_the_docs_set_examples_are_accepted_as_written():
    """Each ``--set`` of the docs' Studies page, as a user types it (bare words in
    a list too), configures the studies that declare its option, or its localizer."""
    section = STUDIES_PAGE.read_text()
    found = dict(re.findall(r"`--set ([\w.-]+)=([^` ]+)", section))
    expected = {"cameras": ["fisheye-180"], "windows": [2, 10], "lstm.train.epochs": 30,
                "scene.width": 640}  # fmt: skip
    assert set(found) == set(expected)
    for key, text in found.items():
        got = []
        for name in STUDIES:
            study = load_study(name)
            if key.split(".")[0] in study.default_conf:
                assignments = parse_assignments([f"{key}={text}"])
                conf, _ = resolve_conf(study.default_conf, study.presets, "full", assignments)
                study.steps.check(conf)
                got.append(thaw(value_at(conf, key)))
        if not got:  # a localizer option
            (setup,) = setup_localizers(["lstm"], None, parse_assignments([f"{key}={text}"]), "cpu")
            got.append(value_at(setup.conf, key.split(".", 1)[1]))
        assert got and all(value == expected[key] for value in got), (key, got)


def test_a_study_option_given_none_is_a_one_line_error(tmp_path, capsys):
    for assignment, needle in (
        ("scene=none", "option --set scene: expected a mapping"),
        ("scene.width=null", "option --set scene.width: expected int"),
        ("deltas=[none]", "option --set deltas: expected a list of finite numbers"),
        ("localizers=[]", "option --set localizers: needs at least one value"),
    ):
        study = "fov" if assignment.startswith("localizers") else "delta"
        code, _, err = call(capsys, "study", study, "--out", tmp_path / "s", "--workdir",
                            tmp_path / "c", "--set", assignment)  # fmt: skip
        assert code == 2 and needle in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "s").exists() and not (tmp_path / "c").exists()


def value_at(conf, path: str):
    for part in path.split("."):
        conf = conf[part]
    return conf


def test_jitter_is_zero_for_a_constant_offset_and_grows_with_noise():
    gt = np.cumsum(np.ones((6, 3)), axis=0)
    frame = pd.DataFrame(gt, columns=["gt_cx", "gt_cy", "gt_cz"]).assign(sequence="a")
    frame[["cx", "cy", "cz"]] = gt + 5.0
    assert jitter_m(frame) == pytest.approx(0.0)
    frame[["cx", "cy", "cz"]] = gt + np.random.default_rng(0).normal(0, 1, gt.shape)
    assert jitter_m(frame) > 0.5


def test_occlusion_states_the_papers_gate_observation_the_right_way_round():
    from locbench.studies.occlusion import PAPER_GATE, gate_findings

    assert "unusually *high*" in PAPER_GATE and "ImageNet" in PAPER_GATE
    frames = ["f0", "f1", "f2", "f3"]

    def table(on: float, off: float) -> pd.DataFrame:
        infos = [json.dumps({"input_gate_median": g}) for g in (off, on, on, off)]
        return pd.DataFrame({"frame": frames, "info": infos})

    random = {"lstm": "random initialization (no ImageNet weights found at x)"}
    lower = gate_findings({"lstm": {s: table(0.2, 0.3) for s in range(3)}}, {"f1", "f2"}, random)
    assert "opposite of the paper's observation" in lower[0]
    assert "cannot test the paper's explanation" in lower[0]
    higher = gate_findings({"lstm": {s: table(0.4, 0.3) for s in range(3)}}, {"f1", "f2"}, {})
    assert "the direction the paper observed" in higher[0]
    one = gate_findings({"lstm": {0: table(0.4, 0.3)}}, {"f1", "f2"}, {})
    assert "no consistent direction" in one[0]  # one seed establishes nothing


def test_studies_run_three_seeds_by_default(tmp_path, monkeypatch):
    from locbench import studies
    from locbench.studies import pipeline

    seen = {}
    monkeypatch.setattr(studies, "load_study", lambda name: _Recorder())
    monkeypatch.setattr(pipeline, "run", lambda name, steps, conf, context: seen.update(
        seeds=context.seeds))  # fmt: skip
    run_study("delta", {}, {"out": tmp_path, "workdir": tmp_path})
    assert seen["seeds"] == (0, 1, 2)
    run_study("delta", {}, {"out": tmp_path, "workdir": tmp_path, "preset": "miniature"})
    assert seen["seeds"] == (0,)


class _Recorder:
    """A stand-in study (the driver that runs it records the context)."""

    name = "recorder"
    default_conf: dict = {}
    presets = {"full": {}, "miniature": {}}
    steps = None


def test_cli_study_errors_are_one_line(tmp_path):
    for extra, needle in (
        (["--set", "cameras=[fisheye-999]"], "cameras"),
        (["--set", "worlds=[]"], "worlds"),
        (["--preset", "huge"], "--preset"),
    ):
        done = subprocess.run(
            [sys.executable, "-m", "locbench", "study", "fov", "--out", str(tmp_path), *extra],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done.returncode == 2, done.stderr
        assert needle in done.stderr and len(done.stderr.strip().splitlines()) == 1


def test_cli_runs_a_study_and_reuses_its_jobs(tmp_path, workdir, capsys, caplog):
    command = [sys.executable, "-m", "locbench", "study", "delta", "--preset", "miniature",
               "--out", str(tmp_path / "delta"), "--workdir", str(workdir),
               "--set", "deltas=[0.0, 0.02]"]  # fmt: skip
    first = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr
    # stdout: the study's table alone; stderr: the progress and the line naming its report
    assert first.stdout.strip() == (tmp_path / "delta" / "table.md").read_text().strip()
    assert "# Study:" not in first.stdout
    assert f"report: {tmp_path / 'delta' / 'index.html'}" in first.stderr
    again = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and "reused" in again.stderr
    assert again.stdout == first.stdout
    table = tmp_path / "delta" / "runs" / "delta0" / "table.md"
    table.unlink()
    # `report` in this process (the two `study` runs start the interpreter)
    with caplog.at_level(logging.INFO, logger="locbench"):
        code, out, _ = call(capsys, "report", tmp_path / "delta")
    assert code == 0 and "2 variant run folder(s)" in caplog.text  # on stderr
    assert out == first.stdout  # the table alone
    assert table.is_file()

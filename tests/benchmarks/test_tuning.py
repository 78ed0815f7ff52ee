"""Choosing a default from tuning-panel rows (locbench/benchmarks/tuning.py)."""

import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from baselines.structure.features import FEATURE_DEFAULTS
from locbench import store
from locbench.benchmarks import tuning
from locbench.benchmarks.panels import panel
from locbench.errors import LocbenchError

SCENES = [f"{s.world}-{s.camera}-0123456789" for s in panel("tuning")]
QUERIES = 60  # the panels' 2 test walks of 30 frames
BASE = np.random.default_rng(0).lognormal(np.log(0.003), 0.5, size=(len(SCENES), QUERIES))


def structure_rows(scale: float, mapping_s: float, query_ms: float, panel_name="tuning"):
    """bench structure rows whose per-query errors are BASE x ``scale``, each times a
    jitter of its own (metres; the rotation 2 degrees per metre)."""
    jitter = np.random.default_rng(round(100 * scale)).lognormal(0.0, 0.3, size=BASE.shape)
    rows = []
    for scene, base in zip(SCENES, BASE * jitter, strict=True):
        t = base * scale
        queries = [{"translation_m": float(x), "rotation_deg": float(2 * x)} for x in t]
        rows.append(
            {
                "scene": scene,
                "panel": panel_name,
                "mapping_s": mapping_s,
                "mean_total_ms": query_ms,
                "median_translation_m": float(np.median(t)),
                "median_rotation_deg": float(np.median(2 * t)),
                "recall_2cm_2deg": float(np.mean(t < 0.02)),
                "queries": queries,
            }
        )
    return rows


def hloc_rows(panel_name="tuning"):
    """hloc's bench peers rows: 1 cm, 0.05°, 80 % recall, 60 s mapping, 600 ms a query."""
    evaluate = {"median_translation_m": 0.01, "median_rotation_deg": 0.05, "recall_2cm_2deg": 0.8}
    return [
        {
            "scene": s,
            "panel": panel_name,
            "pipeline": "hloc",
            "locbench_evaluate": evaluate,
            "mapping_s": 60.0,
            "per_query_ms": 550.0,
            "retrieval_ms": 50.0,
        }
        for s in SCENES
    ]


def candidates(files):
    hloc = tuning.read_hloc(files["hloc"])
    return hloc, [tuning.read_candidate(v, files[v], list(hloc)) for v in ("1600", "720", "640")]


@pytest.fixture
def files(tmp_path):
    """hloc's rows and three candidates: 1600 too slow; 720 qualifies; 640 qualifies,
    faster, its errors 1 % higher (within noise)."""
    out = {"hloc": tmp_path / "hloc.json"}
    store.write_json(out["hloc"], hloc_rows())
    for value, scale, mapping_s in (("1600", 1.0, 40.0), ("720", 1.05, 29.0), ("640", 1.06, 20.0)):
        out[value] = tmp_path / f"{value}.json"
        store.write_json(out[value], structure_rows(scale, mapping_s, 100.0))
    return out


def test_a_candidate_too_slow_misses_the_mapping_target_on_every_scene(files):
    hloc, (slow, mid, fast) = candidates(files)
    assert slow.misses(hloc) == [f"{s}: mapping" for s in SCENES]
    assert mid.misses(hloc) == fast.misses(hloc) == []


def test_the_fastest_value_within_noise_of_the_most_accurate_is_chosen(files):
    hloc, found = candidates(files)
    choice = tuning.choose(found, hloc)
    assert choice.qualifying == ("720", "640") and choice.reference == "720"
    assert tuning.within_noise(choice.differences["640"])
    assert choice.chosen == "640"


def test_a_separated_faster_value_is_not_chosen(files):
    store.write_json(files["640"], structure_rows(1.5, 20.0, 100.0))  # 50 % worse
    hloc, found = candidates(files)
    choice = tuning.choose(found, hloc)
    assert not tuning.within_noise(choice.differences["640"])
    assert choice.reference == choice.chosen == "720"
    text = tuning.markdown("max_image_size", found, hloc, choice)
    assert "max_image_size=640 - max_image_size=720" in text and "separated" in text
    assert text.endswith("Chosen: max_image_size=720 (the most accurate qualifying value: 720).")


def test_no_qualifying_value_changes_nothing(files):
    hloc, found = candidates(files)
    choice = tuning.choose(found[:1], hloc)
    assert choice.chosen is None
    assert tuning.markdown("x", found[:1], hloc, choice).endswith("x stays as it is.")


def test_rows_of_the_test_panel_are_refused(files):
    store.write_json(files["720"], structure_rows(1.0, 29.0, 100.0, panel_name="test"))
    with pytest.raises(LocbenchError, match=r"720\.json: scene .* not of the tuning panel"):
        candidates(files)


def test_a_row_with_other_queries_than_its_panel_is_named(files):
    rows = structure_rows(1.0, 29.0, 100.0)
    rows[2]["queries"] = rows[2]["queries"][:59]
    store.write_json(files["720"], rows)
    with pytest.raises(LocbenchError, match=f"scene {SCENES[2]} has 59 queries, not its panel's"):
        candidates(files)


def test_a_row_without_a_figure_is_named(files):
    rows = structure_rows(1.0, 29.0, 100.0)
    del rows[1]["mapping_s"]
    store.write_json(files["720"], rows)
    with pytest.raises(LocbenchError, match=f"720.json: scene {SCENES[1]} has no 'mapping_s'"):
        candidates(files)


def test_the_command_prints_the_choice_and_refuses_a_bad_file(files, tmp_path):
    command = [
        sys.executable,
        "-m",
        "locbench.benchmarks.tuning",
        "--option",
        "max_image_size",
        "--hloc",
        str(files["hloc"]),
    ]
    given = [f"--candidate={v}={files[v]}" for v in ("1600", "720", "640")]
    done = subprocess.run(command + given, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "Chosen: max_image_size=640" in done.stdout
    assert "| scene | hloc | max_image_size=1600 |" in done.stdout
    (tmp_path / "bad.json").write_text("[1, 2", encoding="utf-8")
    bad = subprocess.run(
        command + [f"--candidate=720={tmp_path / 'bad.json'}"], capture_output=True, text=True
    )
    assert bad.returncode == 2
    assert bad.stderr.count("\n") == 1 and "bad.json: cannot read the rows" in bad.stderr


def test_the_documented_command_prints_the_committed_choice_of_the_default(capsys):
    """docs/benchmarks.md's command, run on the committed rows, prints
    reports/peers/tuning/choice.md, and its choice is sfm-sift's default."""
    root = Path(__file__).resolve().parents[2]
    page = (root / "docs/benchmarks.md").read_text(encoding="utf-8")
    start = page.index("python -m locbench.benchmarks.tuning")
    argv = shlex.split(page[start : page.index("```", start)].replace("\\\n", " "))
    assert argv[:3] == ["python", "-m", "locbench.benchmarks.tuning"] and argv[-2] == ">"
    arguments = [a.replace("reports/", f"{root}/reports/") for a in argv[3:-2]]
    assert tuning.main(arguments) == 0
    printed = capsys.readouterr().out
    assert (root / argv[-1]).read_text(encoding="utf-8") == printed
    assert f"Chosen: max_image_size={FEATURE_DEFAULTS['max_image_size']} " in printed

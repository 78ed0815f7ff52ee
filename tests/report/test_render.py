"""render_report on a hand-built run folder: numbers, formats, determinism."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from locbench.errors import LocbenchError
from locbench.report import format_markdown_table, render_and_format, render_report


def parse_markdown(text: str) -> dict[str, dict[str, str]]:
    """The first pipe table in text: first column -> header -> cell."""
    lines = [line for line in text.splitlines() if line.startswith("|")]
    header = [cell.strip() for cell in lines[0].strip("|").split("|")]
    table = {}
    for line in lines[2:]:
        cells = [cell.strip() for cell in line.strip("|").split("|")]
        table[cells[0]] = dict(zip(header[1:], cells[1:], strict=True))
    return table


def unmark(cell: str) -> str:
    """A cell without its within-noise marks (bold best, leading ≈)."""
    if cell.startswith("**") and cell.endswith("**"):
        return cell[2:-2]
    return cell.removeprefix("≈ ")


def expected_cell(t: float, r: float, fraction: float) -> str:
    """The cell format, computed here from independently derived numbers."""
    cell = f"{t:.2f}m, {r:.2f}°" if math.isfinite(t) else "inf"
    if fraction < 1:
        cell += f" ({math.floor(100 * fraction + 1e-9)}%)"
    return cell


def test_markdown_table_matches_independent_medians(rendered_run):
    SCENES, LOCALIZERS, NEVER_RUN, FAILED_JOB = (
        rendered_run.scenes,
        rendered_run.localizers,
        rendered_run.never_run,
        rendered_run.failed_job,
    )
    table = parse_markdown((rendered_run.run_dir / "table.md").read_text())
    assert list(table) == [*SCENES, "Average"]
    assert list(table["Average"]) == [*LOCALIZERS, NEVER_RUN]  # run order, never-run last
    for scene in SCENES:
        assert table[scene][NEVER_RUN] == "—"
        for localizer in LOCALIZERS:
            if (scene, localizer) == FAILED_JOB:
                assert table[scene][localizer] == "failed"
                continue
            t, r = rendered_run.median(scene, localizer, 0)
            fraction = rendered_run.fraction(scene, localizer, 0)
            assert unmark(table[scene][localizer]) == expected_cell(t, r, fraction)
    cells = [unmark(cell) for row in table.values() for cell in row.values()]
    # The fixture exercises every kind of cell.
    assert any(re.fullmatch(r"[\d.]+m, [\d.]+° \(\d+%\)", c) for c in cells)
    assert any(re.fullmatch(r"[\d.]+m, [\d.]+°", c) for c in cells)
    assert any(c.startswith("inf (") for c in cells)

    for localizer in ("mean-pose", "retrieval"):
        medians = np.array([rendered_run.median(s, localizer, 0) for s in SCENES])
        fraction = np.mean([rendered_run.fraction(s, localizer, 0) for s in SCENES])
        t, r = medians.mean(axis=0)
        assert unmark(table["Average"][localizer]) == expected_cell(t, r, fraction)
    # lstm_reg failed in one scene: its Average covers the other only, and says so.
    (other,) = [s for s in SCENES if s != FAILED_JOB[0]]
    t, r = rendered_run.median(other, "lstm_reg", 0)
    fraction = rendered_run.fraction(other, "lstm_reg", 0)
    assert table["Average"]["lstm_reg"] == expected_cell(t, r, fraction) + " [1/2 scenes]"
    # Within-noise marks: the paired rule on the errors the fixture drew (not read back
    # from the folder), with the run's default block.
    from locbench import run_statistics

    frames = {}
    for scene in SCENES:
        # The fixture's walks: 11 and 12 frames, named <walk>/frame<i>.png from 1.
        walks = [(w, n) for w, n in zip(rendered_run.sequences[scene], (11, 12), strict=True)]
        names = tuple(f"{w}/frame{i + 1:05d}.png" for w, n in walks for i in range(n))
        labels = tuple(w for w, n in walks for _ in range(n))
        for localizer in LOCALIZERS:
            if (scene, localizer) == FAILED_JOB:
                continue
            t, r, localized = rendered_run.errors[scene, localizer, 0]
            frames[scene, localizer] = run_statistics.QueryErrors(
                names,
                labels,
                (0,),
                np.where(localized, t, np.inf)[None],
                np.where(localized, r, 180.0)[None],
            )
    metrics = pd.read_csv(rendered_run.run_dir / "metrics.csv", dtype={"scene": str})
    done = metrics[metrics["status"] == "done"].set_index(["scene", "localizer"])
    for scene in SCENES:
        rows = done.loc[scene]
        finite = rows[np.isfinite(rows["median_translation_m"])]
        best = finite["median_translation_m"].idxmin()
        for localizer in finite.index:
            cell = table[scene][localizer]
            if localizer == best:
                assert cell.startswith("**") and cell.endswith("**")
                continue
            d = run_statistics.paired_difference(frames[scene, best], frames[scene, localizer])
            # ≈ only when neither the translation nor the rotation interval excludes 0
            within = not (d.translation_separated or d.rotation_separated)
            assert cell.startswith("≈ ") == within, (scene, localizer)
        for localizer in set(rows.index) - set(finite.index):
            assert table[scene][localizer] == unmark(table[scene][localizer])  # inf: no mark
    # lstm_reg's Average lacks a scene: it is not compared, the complete ones are.
    assert table["Average"]["lstm_reg"] == unmark(table["Average"]["lstm_reg"])
    assert sum(c.startswith("**") for c in table["Average"].values()) == 1

    printed = format_markdown_table(rendered_run.run_dir)
    assert (rendered_run.run_dir / "table.md").read_text().split("\n\n")[0] in printed
    # the caption (method text) is the files' alone: the printed table stays in sight
    assert "paper's convention" in (rendered_run.run_dir / "table.md").read_text()
    assert "paper's convention" not in printed and "bootstrap" not in printed
    # what `locbench report` prints: the same text, from the tables it has just written
    assert render_and_format(rendered_run.run_dir).table == printed


def test_two_seeds_show_mean_and_std_of_medians(fake_run_two_seeds):
    fake = fake_run_two_seeds
    SCENES = fake.scenes
    render_report(fake.run_dir)
    table = parse_markdown((fake.run_dir / "table.md").read_text())
    for localizer in ("mean-pose", "retrieval"):
        per_seed = np.array([[fake.median(s, localizer, seed) for s in SCENES] for seed in (0, 1)])
        for i, scene in enumerate(SCENES):
            t, r = per_seed[:, i, 0], per_seed[:, i, 1]
            fraction = np.mean([fake.fraction(scene, localizer, seed) for seed in (0, 1)])
            expected = f"{t.mean():.2f}±{t.std(ddof=1):.2f}m, {r.mean():.2f}±{r.std(ddof=1):.2f}°"
            if fraction < 1:
                expected += f" ({math.floor(100 * fraction + 1e-9)}%)"
            assert unmark(table[scene][localizer]) == expected
        averages = per_seed.mean(axis=1)  # (seed, [t, r]): each seed's mean over scenes
        t_text = f"{averages[:, 0].mean():.2f}±{averages[:, 0].std(ddof=1):.2f}m"
        r_text = f"{averages[:, 1].mean():.2f}±{averages[:, 1].std(ddof=1):.2f}°"
        assert unmark(table["Average"][localizer]).startswith(f"{t_text}, {r_text}")
    readme = (fake.run_dir / "README.md").read_text()
    assert "2 seeds (0, 1)" in readme


def test_latex_is_booktabs_and_escaped(rendered_run):
    SCENES, LOCALIZERS = rendered_run.scenes, rendered_run.localizers
    tex = (rendered_run.run_dir / "table.tex").read_text()
    for rule in (r"\toprule", r"\midrule", r"\bottomrule", r"\begin{tabular}", r"\caption{"):
        assert rule in tex
    assert r"lstm\_reg" in tex and r"St\_Marys" in tex
    assert r"$^\circ$" in tex and "°" not in tex and "—" not in tex
    # Outside the column separators, no special character is left unescaped.
    assert not re.search(r"(?<!\\)[%_&#]", tex.replace(" & ", " "))
    body = tex.split(r"\midrule", 1)[1].split(r"\bottomrule")[0]
    rows = [line for line in body.splitlines() if line.endswith(r"\\")]
    assert len(rows) == len(SCENES) + 1
    assert all(row.count(" & ") == len(LOCALIZERS) + 1 for row in rows)
    assert re.search(r"\\midrule\nAverage &", tex)  # the Average row is set off
    details = (rendered_run.run_dir / "details.tex").read_text()
    assert r"\toprule" in details and r"$<$0.25m" in details and "<0.25m" not in details


def test_csv_round_trips_numbers(rendered_run):
    SCENES, LOCALIZERS, NEVER_RUN, FAILED_JOB = (
        rendered_run.scenes,
        rendered_run.localizers,
        rendered_run.never_run,
        rendered_run.failed_job,
    )
    table = pd.read_csv(rendered_run.run_dir / "table.csv", dtype={"scene": str, "localizer": str})
    indexed = table.set_index(["scene", "localizer"])
    assert pd.api.types.is_float_dtype(table["median_translation_m"])
    for scene in SCENES:
        for localizer in LOCALIZERS:
            row = indexed.loc[(scene, localizer)]
            if (scene, localizer) == FAILED_JOB:
                assert row["status"] == "failed" and math.isnan(row["median_translation_m"])
                continue
            t, r = rendered_run.median(scene, localizer, 0)
            assert row["median_translation_m"] == t  # exact: written with 17 digits, inf as inf
            assert row["median_rotation_deg"] == r
            assert row["localized_fraction"] == rendered_run.fraction(scene, localizer, 0)
        assert indexed.loc[(scene, NEVER_RUN)]["status"] == "missing"
    assert indexed.loc[("Average", "lstm_reg")]["scenes_done"] == 1

    details = pd.read_csv(rendered_run.run_dir / "details.csv").set_index(["scene", "localizer"])
    t_err, r_err, _ = rendered_run.errors["KingsCollege", "retrieval", 0]
    expected = np.mean((t_err <= 5) & (r_err <= 10))
    assert details.loc[("KingsCollege", "retrieval")]["recall_5m_10deg"] == pytest.approx(expected)


def test_render_twice_is_byte_identical(fake_run):
    SCENES, SEQUENCES = fake_run.scenes, fake_run.sequences
    first_paths = render_report(fake_run.run_dir)
    first = {path: path.read_bytes() for path in first_paths}
    second_paths = render_report(fake_run.run_dir)
    assert second_paths == first_paths
    assert {path: path.read_bytes() for path in second_paths} == first
    # `locbench report` runs in a fresh process: same bytes there too (fonts, caches).
    for path in first_paths:
        path.unlink()
    code = "import sys; from locbench.report import render_report; render_report(sys.argv[1])"
    subprocess.run([sys.executable, "-c", code, str(fake_run.run_dir)], check=True)
    assert {path: path.read_bytes() for path in first_paths} == first

    pngs = sorted(p.name for p in first_paths if p.suffix == ".png")
    expected = [f"errors_cambridge_{s}.png" for s in SCENES] + [
        f"trajectory_cambridge_{s}_{q}.png" for s in SCENES for q in SEQUENCES[s]
    ]
    assert pngs == sorted(expected)
    for path in first_paths:
        if path.suffix == ".png":
            assert first[path].startswith(b"\x89PNG") and len(first[path]) > 5000
            assert b"Software" not in first[path]


def test_readme_embeds_tables_plots_and_notes(rendered_run):
    readme = (rendered_run.run_dir / "README.md").read_text()
    assert (rendered_run.run_dir / "table.md").read_text().split("\n\n")[0] in readme
    assert "| Scene        | Localizer" in readme  # the wide table
    assert "lstm_reg: ImageNet weights not found, random initialization" in readme
    assert "JobFailed: no map" in readme
    assert "wall time 12.5 s; the jobs took 60.2 s to fit and localize" in readme
    assert "locbench report RUN_DIR" in readme and "locbench compare --dataset cambridge" in readme
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", readme)
    assert len(links) == 6
    assert all(
        not Path(link).is_absolute() and (rendered_run.run_dir / link).is_file() for link in links
    )
    assert str(rendered_run.run_dir) not in readme  # movable: nothing depends on the location


def test_report_from_job_records_when_metrics_csv_is_missing(tmp_path, fake_run, make_fake_run):
    partial = make_fake_run(tmp_path / "no_csv", metrics_csv=False)
    render_report(partial.run_dir)
    render_report(fake_run.run_dir)
    assert (partial.run_dir / "table.md").read_bytes() == (
        fake_run.run_dir / "table.md"
    ).read_bytes()


def test_not_a_run_folder_is_a_user_error(tmp_path):
    with pytest.raises(LocbenchError, match="no run.json"):
        render_report(tmp_path)


def set_reference(run_dir: Path, reference: str | None) -> None:
    """Record a reference in run.json, as `compare --reference` does."""
    manifest = json.loads((run_dir / "run.json").read_text())
    manifest["reference"] = reference
    (run_dir / "run.json").write_text(json.dumps(manifest))


PAPER_COLUMNS = [
    f"{method} (published: FishNet)"
    for method in ("2D-3D matching", "PoseNet", "Bayesian PoseNet", "LSTM", "LSTM-Reg")
]


def test_reference_paper_in_the_manifest_adds_published_columns(fake_run, rendered_run):
    run_dir = fake_run.run_dir
    # rendered_run: the same fixture data, rendered without a reference.
    plain = {name: (rendered_run.run_dir / name).read_text() for name in ("table.md", "table.csv")}
    assert "(published" not in plain["table.md"] and "Published numbers" not in plain["table.md"]
    assert "source" not in plain["table.csv"].splitlines()[0].split(",")

    set_reference(run_dir, "paper")
    first = {path: path.read_bytes() for path in render_report(run_dir)}
    table = parse_markdown((run_dir / "table.md").read_text())
    posenet = "PoseNet (published: FishNet)"
    # --localizers order; 2D-3D matching next to its twin sfm-sift, the columns whose twin
    # did not run after the measured ones, in the paper's order.
    assert list(table["Average"]) == [*fake_run.localizers, fake_run.never_run, *PAPER_COLUMNS]
    assert table["KingsCollege"][posenet] == "1.92m, 5.92°"  # FishNet Table 1
    assert table["St_Marys"][posenet] == "2.65m, 8.48°"  # matched to StMarysChurch by name
    # Not the paper's four scenes: the mean over this table's two.
    assert table["Average"][posenet] == f"{(1.92 + 2.65) / 2:.2f}m, {(5.92 + 8.48) / 2:.2f}°"
    # The measured cells are the same as without the reference.
    assert parse_markdown(plain["table.md"]) == {
        scene: {k: v for k, v in row.items() if k not in PAPER_COLUMNS}
        for scene, row in table.items()
    }
    md = (run_dir / "table.md").read_text()
    note = md.split("Published numbers (paper):")[1]
    assert "not measured here" in note and "torchvision's GoogLeNet" in note
    assert note.count(". ") <= 3  # short: the legend is in the README
    readme = (run_dir / "README.md").read_text()
    legend = readme.split("## Published numbers")[1].split("## Details")[0]
    assert "Table 1 (Cambridge Landmarks" in legend and "Ground truth:" in legend
    assert "St_Marys = St Mary's Church" in legend and "5.40°" in legend  # the disagreement
    assert posenet in (run_dir / "table.tex").read_text()
    assert posenet in format_markdown_table(run_dir)

    csv = pd.read_csv(run_dir / "table.csv", keep_default_na=False, na_values=["nan"])
    published = csv[csv["status"] == "published"]
    assert list(dict.fromkeys(published["localizer"])) == PAPER_COLUMNS
    kings = published[(published["localizer"] == posenet) & (published["scene"] == "KingsCollege")]
    assert kings["median_translation_m"].iloc[0] == 1.92
    assert "FishNet" in kings["source"].iloc[0] and "Table 1" in kings["source"].iloc[0]
    assert set(csv.loc[csv["status"] != "published", "source"]) == {""}

    # `locbench report` re-renders the same bytes from the files.
    assert {path: path.read_bytes() for path in render_report(run_dir)} == first


def test_without_localizers_in_the_command_columns_are_in_the_paper_order(fake_run):
    manifest = json.loads((fake_run.run_dir / "run.json").read_text())
    manifest["command"] = ["locbench", "compare", "--dataset", "cambridge"]
    manifest["reference"] = "literature"
    (fake_run.run_dir / "run.json").write_text(json.dumps(manifest))
    render_report(fake_run.run_dir)
    header = list(parse_markdown((fake_run.run_dir / "table.md").read_text())["Average"])
    measured = [c for c in header if "(published" not in c]
    assert measured == ["sfm-sift", "lstm_reg", "retrieval", "mean-pose"]
    # Every published column sits right after its twin's place (sfm-sift's group first).
    assert header[0] == "sfm-sift" and header[1] == "2D-3D matching (published: FishNet)"
    assert "Active Search (published: hloc)" in header[:5]
    assert header.index("PoseNet (published: Kendall 2015)") < header.index("lstm_reg")
    assert header.index("lstm_reg") < header.index("retrieval")


def test_reference_without_bundled_numbers_or_unknown_is_a_note(fake_run):
    import dataclasses

    from locbench.report.render import run_job_sets, run_paper_table
    from locbench.runfolder import load_run

    set_reference(fake_run.run_dir, "paper")
    run = load_run(fake_run.run_dir)
    synthetic = dataclasses.replace(
        run,
        manifest={**run.manifest, "dataset": "synthetic"},
        metrics=run.metrics.assign(dataset="synthetic"),
    )
    (job_set,) = run_job_sets(synthetic)
    paper = run_paper_table(synthetic, job_set)
    assert not any("(published" in c for c in paper.table.columns)
    assert paper.note.startswith("Published numbers (paper): none are bundled for synthetic")
    assert "status" in paper.summary and "published" not in set(paper.summary["status"])

    set_reference(fake_run.run_dir, "somebook")
    render_report(fake_run.run_dir)
    md = (fake_run.run_dir / "table.md").read_text()
    assert "reference 'somebook' is not bundled" in md and "(published" not in md

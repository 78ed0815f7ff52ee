"""What the studies share: configuration, synthetic scenes, runs, tables and the study folder.

A study module declares ``name``, ``description``, ``default_conf`` (plain data,
merged with a preset and the user's ``--set`` values, then frozen) and
``main(conf, context) -> Path``. It runs one or more comparisons through the
runner, each a complete run folder ``<out>/runs/<variant>`` (finished jobs are
reused, so an interrupted study resumes), then writes its own tables and plots
from those folders' files::

    <out>/study.json          study, preset, configuration, variants, versions
    <out>/README.md           the study's tables and plots, and how to regenerate them
    <out>/table.md|.tex|.csv  the study's table(s)
    <out>/plots/*.png
    <out>/runs/<variant>/     a full run folder (``locbench report`` works on it)
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from locbench import __version__, run_statistics, store
from locbench.aggregate import job_seconds as runner_job_seconds
from locbench.config import digest, freeze, merge, thaw
from locbench.datasets.synthetic import SyntheticConfig, scene_name
from locbench.datasets.synthetic.generator import ensure_scene, split_scene_name
from locbench.errors import ConfigError, LocbenchError
from locbench.machine import machine_info, package_versions, resolve_device
from locbench.records import StudyManifest
from locbench.report.plots import figure_png
from locbench.runner import RunResult

if TYPE_CHECKING:
    from locbench.executors import Executor

log = logging.getLogger(__name__)

STUDY_FILE = "study.json"
PLOTS_DIR = "plots"
SCENE_DEFAULTS: dict[str, Any] = SyntheticConfig().to_dict()
# The studies' scenes: the default worlds and walks at half the image size and about half
# the frames, so that all four studies finish in about 40 minutes on a 2-core CPU (the
# learners' quick preset sees 128-pixel images either way).
STUDY_SCENE: dict[str, Any] = {
    **SCENE_DEFAULTS,
    "width": 320,
    "height": 240,
    "train_frames": 40,
    "test_frames": 25,
}

# The miniature preset (smoke tests, a first look at a new machine): a tiny world,
# a few frames, one training epoch. Its numbers mean nothing; its files are complete.
MINIATURE_SCENE: dict[str, Any] = {
    "width": 64,
    "height": 48,
    "supersample": 1,
    "train_sequences": 2,
    "train_frames": 6,
    "test_sequences": 1,
    "test_frames": 6,
}
MINIATURE_LEARNING: dict[str, Any] = {
    "backbone": {"freeze_until": "all", "cached_crops": 0, "calibration_frames": 8},
    "input": {"resize": 32, "crop": 32},
    "train": {"epochs": 1, "val_fraction": 0.5},
    "inference_batch": 8,
}
MINIATURE_LOCALIZERS: dict[str, Any] = {
    name: MINIATURE_LEARNING for name in ("posenet", "bayesian-posenet", "lstm", "lstm-reg")
}
MINIATURE_LOCALIZERS["bayesian-posenet"] = {**MINIATURE_LEARNING, "mc_samples": 2}


@dataclass(frozen=True)
class StudyContext:
    """Where and how a study runs (the CLI builds it from its options).

    Attributes:
        out: the study folder.
        workdir: the model cache shared with ``locbench compare``.
        device: ``auto``, ``cpu`` or ``cuda``.
        seeds: one job per seed in every variant.
        preset: the study preset's name (recorded).
        localizer_options: ``--set`` values for localizers, ``{"lstm": {...}}`` or
            ``{"key": v}`` for every selected localizer declaring ``key``.
        overwrite: redo finished jobs and refit cached models.
        command: the command line (recorded).
        executor: where the jobs run (:mod:`locbench.executors`; None: this process).
        reference: published numbers to set beside the study's tables (``--reference``,
            a key of :data:`locbench.report.literature.REFERENCES`), or None.
        block: moving-block length (frames) of the paired rule behind the ≈ marks and
            the findings (``--block``; None: the variant folders', else the default).
    """

    out: Path
    workdir: Path
    device: str = "auto"
    seeds: tuple[int, ...] = (0, 1, 2)
    preset: str = "full"
    localizer_options: Mapping[str, Any] | None = None
    overwrite: bool = False
    command: str = ""
    executor: Executor | None = None
    reference: str | None = None
    block: int | None = None


def resolve_conf(
    default_conf: Mapping[str, Any],
    presets: Mapping[str, Mapping[str, Any]],
    preset: str,
    assignments: Mapping[str, Any],
) -> tuple[Mapping[str, Any], dict[str, Any]]:
    """Split ``--set`` values into the study's options and localizer options.

    Keys the study declares configure the study (``cameras=[fisheye-180]``); any
    other key is a localizer option (``lstm.train.epochs=5``), checked by the
    runner. A preset holds ``conf`` (study options) and ``localizers``.

    Returns:
        (frozen study configuration, localizer options).
    """
    if preset not in presets:
        known = ", ".join(presets)
        raise ConfigError(f"option --preset: unknown study preset {preset!r} (known: {known})")
    chosen = presets[preset]
    study_user = {k: v for k, v in assignments.items() if k in default_conf}
    localizer_user = {k: v for k, v in assignments.items() if k not in default_conf}
    conf = merge(merge(default_conf, chosen.get("conf", {})), study_user)
    return freeze(conf), merge(chosen.get("localizers", {}), localizer_user, strict=False)


def options_for(localizer_options: Mapping[str, Any] | None, names: Sequence[str]) -> dict:
    """The localizer options that concern a variant running ``names``: the shared keys and
    the sections of those localizers (a section for an installed localizer the variant does
    not run is left out, so one ``--set lstm.window=4`` can serve a whole study)."""
    from locbench.localizer import list_localizers

    known = {name for name, _, _ in list_localizers()} | set(names)
    options = dict(localizer_options or {})
    return {k: v for k, v in options.items() if k not in known or k in names}


def synthetic_config(scene_conf: Mapping[str, Any]) -> SyntheticConfig:
    """The generator options of a study's ``scene`` configuration."""
    config = SyntheticConfig(**thaw(scene_conf))
    config.validate()
    return config


def scene_root(workdir: Path, config: SyntheticConfig) -> Path | None:
    """Where a study's synthetic scenes live: None (the dataset's own cache, shared with
    ``locbench compare``) for the default options, else a folder keyed by the options."""
    if config == SyntheticConfig():
        return None
    return Path(workdir) / "synthetic" / f"options-{digest(config.to_dict(), length=10)}"


def prepare_scenes(root: Path | None, names: Sequence[str], config: SyntheticConfig) -> None:
    """Render the scenes under ``root`` that are missing or were made with other options."""
    if root is None:
        return  # the dataset renders its cache on first use
    for name in names:
        world, camera = split_scene_name(name)
        folder = Path(root) / name
        if ensure_scene(folder, world, camera, config, required=config):
            log.info("rendered %s into %s", name, folder)


def scene_names(worlds: Sequence[str], cameras: Sequence[str]) -> list[str]:
    return [scene_name(w, c) for w in worlds for c in cameras]


def scene_folder(context: StudyContext, scene_conf: Mapping[str, Any], scene: str) -> Path:
    """The folder of a study scene (for its ``locbench_scene.json``)."""
    from locbench.datasets.synthetic import SyntheticDataset

    config = synthetic_config(scene_conf)
    root = scene_root(context.workdir, config) or SyntheticDataset(config).default_root()
    return Path(root) / scene


def read_metrics(run_dir: Path) -> pd.DataFrame:
    """A variant's ``metrics.csv`` as the report reads it."""
    from locbench.report.render import load_run

    return load_run(run_dir).metrics


def read_job_predictions(run_dir: Path, job_id: str) -> pd.DataFrame | None:
    """A job's ``predictions.csv`` (one row per test frame), or None if it has none or it
    does not match its job.json (an unusable job)."""
    directory = store.job_dir(run_dir, job_id)
    try:
        record = store.read_job(directory)
        return store.load_predictions(directory, record) if record is not None else None
    except LocbenchError:
        return None


def read_study_variants(study_dir: Path) -> tuple[StudyManifest, list[Path]]:
    """A study folder's ``study.json`` and its variants' run folders, every one checked
    before anything is written: each a folder below the study (after resolving links)
    that holds a ``run.json``.

    Raises:
        DamagedRecord: study.json does not parse, or a variant is not a relative path
            below the study (exit code 1).
        LocbenchError: a variant resolves outside the study or is not a run folder.
    """
    study_dir = Path(study_dir)
    path = study_dir / STUDY_FILE
    manifest = StudyManifest.read(path)
    folders = []
    for label, relative in manifest.variants.items():
        folder = study_dir / relative
        target = store.check_inside(study_dir, folder)
        if target == study_dir.resolve():
            raise LocbenchError(f"{path}: variant {label!r} is the study folder itself")
        if not (folder / store.RUN_FILE).is_file():
            raise LocbenchError(
                f"{path}: variant {label!r}: {folder} is not a run folder (no {store.RUN_FILE})"
            )
        folders.append(folder)
    return manifest, folders


def seed_medians(metrics: pd.DataFrame, localizer: str, scene: str | None = None) -> np.ndarray:
    """Per-seed median translation errors (m) of a localizer; a failed job counts as inf."""
    rows = metrics[metrics["localizer"] == localizer]
    if scene is not None:
        rows = rows[rows["scene"] == scene]
    values = rows["median_translation_m"].to_numpy(dtype=float)
    return np.where(rows["status"].to_numpy() == "done", values, np.inf)


def write_study(
    context: StudyContext,
    name: str,
    conf: Mapping[str, Any],
    *,
    started: float,
    readme: str,
    tables: Mapping[str, str],
    plots: Mapping[str, Any],
    variants: Mapping[str, str],
    results: Sequence[RunResult],
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write the study folder's files (atomically each) and return its README path.

    Args:
        tables: ``{"table.md": text, ...}``.
        plots: ``{"name.png": matplotlib Figure}`` written under ``plots/``.
        variants: ``{label: run folder relative to out}``.
        results: the variants' run results (for the jobs' time and failures).
        extra: more facts for ``study.json`` (e.g. the occluded frames).
    """
    out = Path(context.out)
    with store.Transaction(out) as tx:  # all or nothing, never outside the study folder
        for relative, text in tables.items():
            tx.write_text(out / relative, text)
        for relative, figure in plots.items():
            tx.write_bytes(out / PLOTS_DIR / relative, figure_png(figure))
        tx.write_text(out / "README.md", readme)
        tx.write_json(
            out / STUDY_FILE,
            _study_manifest(context, name, conf, started, variants, results, extra),
        )
    return out / "README.md"


def _study_manifest(
    context: StudyContext,
    name: str,
    conf: Mapping[str, Any],
    started: float,
    variants: Mapping[str, str],
    results: Sequence[RunResult],
    extra: Mapping[str, Any] | None,
) -> dict[str, Any]:
    manifest = {
        "study": name,
        "locbench_version": __version__,
        "command": context.command,
        "created": datetime.fromtimestamp(started, timezone.utc).isoformat(timespec="seconds"),
        "preset": context.preset,
        "conf": thaw(conf),
        "localizer_options": thaw(context.localizer_options or {}),
        "seeds": list(context.seeds),
        "device": resolve_device(context.device),  # resolved, as in run.json
        "reference": context.reference,
        "variants": dict(variants),
        "machine": machine_info(resolve_device(context.device)),
        "versions": package_versions(),
        "wall_s": time.time() - started,  # this invocation (short when jobs are reused)
        "job_s": job_seconds(results),
        "failed_jobs": failed_notes(results),
        **(extra or {}),
    }
    return StudyManifest.from_json(
        store.json_safe(manifest), Path(context.out) / STUDY_FILE
    ).to_json()


def check_names(option: str, values: Sequence[str], known: Sequence[str]) -> None:
    """Raise a one-line error for a value of ``option`` outside ``known``."""
    for value in values:
        if value not in known:
            raise ConfigError(
                f"option --set {option}: unknown value {value!r} (known: {', '.join(known)})"
            )
    if not values:
        raise ConfigError(f"option --set {option}: needs at least one value")


def failed_notes(results: Sequence[RunResult]) -> list[str]:
    """One line per failed job of the study's runs (they count as failures in the tables)."""
    return [
        f"{r['scene']} {r['localizer']} seed {r['seed']}: {r.get('message')}"
        for result in results
        for r in result.failed
    ]


def job_seconds(results: Sequence[RunResult]) -> float:
    """:func:`locbench.aggregate.job_seconds` over every variant of the study."""
    return runner_job_seconds([r for result in results for r in result.records])


def readme_header(
    title: str, description: str, context: StudyContext, results: Sequence[RunResult]
) -> str:
    """The opening lines of a study README: what it is and how to regenerate it."""
    command = context.command or "locbench study ..."
    return (
        f"# {title}\n\n{description}\n\n"
        f"Regenerate with `{command}` (finished jobs are reused; add `--overwrite` to redo "
        f"them). Preset `{context.preset}`, seeds {', '.join(map(str, context.seeds))}, "
        f"device {context.device}; the jobs took {job_seconds(results) / 60:.1f} min to fit "
        "and localize (scene rendering not included; a model already in the cache counts "
        "0). Each variant is a complete run folder under `runs/`, with its own README, "
        "tables and plots; `study.json` records the configuration and versions.\n"
    )


def markdown_table(frame: pd.DataFrame) -> str:
    return frame.to_markdown(index=False, disable_numparse=True) + "\n"


def latex_table(frame: pd.DataFrame, caption: str, label: str) -> str:
    """The run tables' LaTeX (booktabs; bold and ``≈`` marks carried over)."""
    from locbench.report import tables

    return tables.to_latex(frame, caption=caption, label=label) + "\n"


def format_pair(t_m: float, r_deg: float) -> str:
    """``1.23 m, 4.56°``; failures (inf) as ``inf``."""
    if not np.isfinite(t_m):
        return "failed" if np.isnan(t_m) else "inf"
    return f"{t_m:.2f} m, {r_deg:.2f}°"


def cell_errors(
    run: Any, localizer: str, scene: str, queries: Sequence[str] = ()
) -> run_statistics.QueryErrors | None:
    """The per-query translation errors of one cell of a variant (its loaded run folder,
    :func:`locbench.report.render.load_run`), one row per seed: the finished jobs'
    predictions, and for a failed job a row of failures (inf m) over the cell's queries
    (else ``queries``). None when the cell has no job, or no query to count failures on."""
    from locbench.report.render import run_query_errors

    rows = run.metrics[(run.metrics["localizer"] == localizer) & (run.metrics["scene"] == scene)]
    if not len(rows):
        return None
    dataset = str(rows["dataset"].iloc[0])
    job_set = run_statistics.JobSet(
        dataset, (scene,), (localizer,), tuple(int(s) for s in rows["seed"])
    )
    found = run_query_errors(run, job_set).get((scene, localizer))
    failed = sorted({int(s) for s in rows.loc[rows["status"] != "done", "seed"]})
    if not failed:
        return found
    names = found.queries if found is not None else tuple(queries)
    if not names:
        return None
    sequences = found.sequences if found is not None else tuple(q.split("/")[0] for q in names)
    errors = [
        *(found.errors if found is not None else []),
        *[np.full(len(names), np.inf)] * len(failed),
    ]
    seeds = (*(found.seeds if found is not None else ()), *failed)
    return run_statistics.QueryErrors(tuple(names), tuple(sequences), seeds, np.vstack(errors))


@dataclass(frozen=True)
class Comparison:
    """Cell b against cell a by the paired rule (:func:`locbench.run_statistics.paired_difference`).

    Attributes:
        median_a_m, median_b_m: each cell's mean over seeds of its median translation
            error (a failed job counts as inf).
        difference: the paired bootstrap of b - a; None when the cells cannot be paired
            (no predictions, different queries): then nothing is separated.
    """

    median_a_m: float
    median_b_m: float
    difference: run_statistics.PairedDifference | None

    @property
    def separated(self) -> bool:
        return self.difference is not None and self.difference.separated


def compare_cells(
    run_a: Path, a: tuple[str, str], b: tuple[str, str], run_b: Path | None = None
) -> Comparison:
    """Cell b (``(localizer, scene)``, of the variant folder ``run_b``, default ``run_a``)
    against cell a, by the paired moving-block bootstrap of the difference of their
    medians on the queries they share (the block length of ``run_a``'s tables). A failed
    cell is worse than any result and two failed cells do not differ, as the rule gives."""
    from locbench.report.render import load_run, run_block

    first = load_run(run_a)
    other = first if run_b is None else load_run(run_b)
    ma = float(np.mean(seed_medians(first.metrics, a[0], a[1])))
    mb = float(np.mean(seed_medians(other.metrics, b[0], b[1])))
    errors_a = cell_errors(first, *a)
    errors_b = cell_errors(other, *b, queries=errors_a.queries if errors_a else ())
    if errors_a is None and errors_b is not None:
        errors_a = cell_errors(first, *a, queries=errors_b.queries)
    if errors_a is None or errors_b is None:
        return Comparison(ma, mb, None)
    difference = run_statistics.paired_difference(errors_a, errors_b, block=run_block(first))
    return Comparison(ma, mb, difference)


def metres(value: float, signed: bool = False) -> str:
    """A length in metres for a finding: two decimals from 0.1 m up, below it two
    significant digits (sfm-sift's differences are millimetres); ``signed``: with + or -."""
    sign = "+" if signed else ""
    if value == 0 or not math.isfinite(value) or abs(value) >= 0.1:
        return f"{value:{sign}.2f}"
    return f"{value:{sign}.2g}"


def verdict(comparison: Comparison) -> str:
    """The paired rule's verdict on a comparison, with its interval, for a finding."""
    d = comparison.difference
    if d is None:
        return "not compared (the two cells share no queries): no finding"
    bounds = f"[{metres(d.low_m)}, {metres(d.high_m)}] m"
    interval = f"paired 95% interval of the difference {bounds}"
    if d.separated:
        return f"separated by the paired rule ({interval} excludes 0)"
    return f"not separated by the paired rule ({interval} contains 0): no finding"


def brief_verdict(comparison: Comparison) -> str:
    """The paired rule's verdict in a few words: the difference b - a, its interval, and
    whether it is separated (a finding) or not."""
    d = comparison.difference
    if d is None:
        return "not compared: no shared queries"
    word = "separated" if d.separated else "not separated"
    bounds = f"[{metres(d.low_m)}, {metres(d.high_m)}] m"
    return f"{metres(d.difference_m, signed=True)} m, paired 95% interval {bounds}, {word}"


WINDOWINGS = {"sliding": "sliding windows", "blocks": "blocks of T frames"}


def test_windowings(conf: Mapping[str, Any]) -> list[str]:
    """A study's ``test_windows`` option: the LSTMs' test windowings, in order, once each;
    the first is the one its findings are stated for."""
    windowings = list(dict.fromkeys(conf["test_windows"]))
    if not windowings or set(windowings) - set(WINDOWINGS):
        raise ConfigError(f"option --set test_windows: a list of {' and/or '.join(WINDOWINGS)}")
    return windowings


def windowing_findings(
    base_run: Path,
    other_runs: Mapping[str, Path],
    localizers: Sequence[str],
    scene: str,
    base: str = "sliding",
    prefix: str = "",
) -> list[str]:
    """Each LSTM answering in another test windowing (name -> its variant folder) against
    the ``base`` windowing (``base_run``), from the same fits, by the paired rule over all
    test queries and the study's seeds; ``prefix`` starts each line."""
    lines = []
    for windows, other_run in other_runs.items():
        for localizer in localizers:
            c = compare_cells(base_run, (localizer, scene), (localizer, scene), other_run)
            lines.append(
                f"{prefix}{localizer}, {WINDOWINGS[windows]} against {WINDOWINGS[base]} "
                f"(same fits): {c.median_b_m:.2f} m against {c.median_a_m:.2f} m, "
                f"{verdict(c)}."
            )
    return lines


PAIRED_RULE = (
    "A finding is stated only when the paired rule separates it: both cells resampled at "
    "the same test queries, in blocks of consecutive frames within each test walk, and "
    "the 95% bootstrap interval of the difference of their medians (each the mean of its "
    "per-seed medians) excludes 0."
)

CELL_NOTE = (
    "Cells: median translation and rotation error over all test queries (a query that was "
    "not localized counts as inf m, 180°), the localized fraction in parentheses when below "
    "100%; with several seeds, mean ± standard deviation of the per-seed medians. Average: "
    "the mean over rows of the per-row medians (the paper's convention). Bold: the row's "
    "lowest median translation error; ≈: a cell whose difference to the bold one has a "
    "paired bootstrap 95% interval that contains 0 (both resampled at the same queries, in "
    "blocks of consecutive frames within each test walk; Average: the mean of the per-row "
    "differences), so the table cannot tell the two apart."
)


def cell_text(metrics: pd.DataFrame, scene: str, localizer: str, seeds: Sequence[int]) -> str:
    """A table cell in the run tables' format (seeds, failures, localized fraction)."""
    from locbench.report import tables

    job_set = run_statistics.JobSet("synthetic", (scene,), (localizer,), tuple(seeds))
    cell = run_statistics.summarize(metrics, job_set).cell(scene, localizer)
    return tables.format_cell(cell) if cell is not None else tables.MISSING_CELL

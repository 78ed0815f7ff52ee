"""A hand-built run folder, written through locbench.store as the runner writes it."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from locbench import jobs, metrics, store
from locbench.geometry import Pose, look_at

DATASET = "cambridge"
SCENES = ("KingsCollege", "St_Marys")
SEQUENCES = {"KingsCollege": ("seq2", "seq7"), "St_Marys": ("seq1", "seq4")}
FRAMES = (11, 12)  # odd total per scene (23): np.median is a data element, independently
# name -> (translation noise m, rotation noise deg, failed-frame fraction)
LOCALIZERS = {
    "mean-pose": (6.0, 25.0, 0.0),
    "retrieval": (1.5, 6.0, 0.15),
    "lstm_reg": (0.8, 3.0, 0.6),
}
FAILED_JOB = ("St_Marys", "lstm_reg")
NEVER_RUN = "sfm-sift"  # declared in run.json, no job: its cells are missing


@dataclass
class FakeRun:
    """The folder and the per-frame truth the tests compare against."""

    run_dir: Path
    seeds: tuple[int, ...]
    dataset: str = DATASET
    scenes: tuple[str, ...] = SCENES
    sequences: dict[str, tuple[str, ...]] = field(default_factory=lambda: dict(SEQUENCES))
    localizers: tuple[str, ...] = tuple(LOCALIZERS)
    failed_job: tuple[str, str] = FAILED_JOB
    never_run: str = NEVER_RUN
    # (scene, localizer, seed) -> (translation errors (N,), rotation errors (N,), localized (N,))
    errors: dict[tuple[str, str, int], tuple[np.ndarray, np.ndarray, np.ndarray]] = field(
        default_factory=dict
    )

    def median(self, scene: str, localizer: str, seed: int) -> tuple[float, float]:
        t, r, _ = self.errors[scene, localizer, seed]
        return float(np.median(t)), float(np.median(r))

    def fraction(self, scene: str, localizer: str, seed: int) -> float:
        return float(np.mean(self.errors[scene, localizer, seed][2]))


def _ground_truth(scene_index: int) -> list[tuple[str, str, Pose]]:
    """Test frames of a scene: a curved walk in a world whose up axis is y (not z)."""
    out = []
    for s, sequence in enumerate(SEQUENCES[SCENES[scene_index]]):
        for i in range(FRAMES[s]):
            angle = 0.15 * i + s
            centre = np.array([20 * np.cos(angle), 1.6, 12 * np.sin(angle)]) + 5 * scene_index
            target = centre + np.array([-np.sin(angle), 0.0, np.cos(angle)])
            out.append(
                (sequence, f"{sequence}/frame{i + 1:05d}.png", look_at(centre, target, (0, 1, 0)))
            )
    return out


def _perturb(pose: Pose, rng: np.random.Generator, sigma_m: float, sigma_deg: float) -> Pose:
    axis = rng.normal(size=3)
    angle = np.deg2rad(abs(rng.normal(0, sigma_deg)))
    k = axis / np.linalg.norm(axis)
    skew = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    delta = np.eye(3) + np.sin(angle) * skew + (1 - np.cos(angle)) * skew @ skew
    rotation = delta @ pose.R
    centre = pose.centre + rng.normal(0, sigma_m, 3)
    return Pose(rotation, -rotation @ centre)


def _prediction_rows(truth, estimates, errors, times) -> pd.DataFrame:
    rows = []
    for (sequence, frame, gt), est, (t_err, r_err), time_s in zip(
        truth, estimates, errors, times, strict=True
    ):
        row = {"sequence": sequence, "frame": frame, "localized": est is not None}
        values = (*est.quat, *est.t, *est.centre) if est is not None else (np.nan,) * 10
        keys = ["qw", "qx", "qy", "qz", "tx", "ty", "tz", "cx", "cy", "cz"]
        row.update(dict(zip(keys, values, strict=True)))
        gt_values = (*gt.quat, *gt.t, *gt.centre)
        gt_keys = [
            "gt_qw",
            "gt_qx",
            "gt_qy",
            "gt_qz",
            "gt_tx",
            "gt_ty",
            "gt_tz",
            "gt_cx",
            "gt_cy",
            "gt_cz",
        ]
        row.update(dict(zip(gt_keys, gt_values, strict=True)))
        row.update(
            translation_error_m=t_err,
            rotation_error_deg=r_err,
            time_s=time_s,
            info=json.dumps({"inliers": 0 if est is None else 50}),
        )
        rows.append(row)
    return pd.DataFrame(rows, columns=store.PREDICTION_COLUMNS)


def build_run(run_dir: Path, seeds: tuple[int, ...] = (0,), *, metrics_csv: bool = True) -> FakeRun:
    """Write run.json, metrics.csv and jobs/ for SCENES x LOCALIZERS x seeds."""
    fake = FakeRun(run_dir, seeds)
    records, job_ids = [], []
    for scene_index, scene in enumerate(SCENES):
        truth = _ground_truth(scene_index)
        for localizer, (sigma_m, sigma_deg, fail) in LOCALIZERS.items():
            for seed in seeds:
                job_id = jobs.job_id(DATASET, scene, localizer, seed)
                job_ids.append(job_id)
                base = {"dataset": DATASET, "scene": scene, "localizer": localizer, "seed": seed}
                if (scene, localizer) == FAILED_JOB:
                    record = {
                        **base,
                        "status": "failed",
                        "message": "JobFailed: no map",
                        "metrics": {},
                    }
                    store.write_json(store.job_dir(run_dir, job_id) / store.JOB_FILE, record)
                    records.append(record)
                    continue
                rng = np.random.default_rng(1000 * scene_index + 10 * seed + len(localizer))
                failed = rng.random(len(truth)) < fail
                estimates = [
                    None if f else _perturb(gt, rng, sigma_m, sigma_deg)
                    for f, (_, _, gt) in zip(failed, truth, strict=True)
                ]
                errors = metrics.frame_errors(estimates, [gt for _, _, gt in truth])
                times = rng.uniform(0.01, 0.03, len(truth))
                summary = metrics.summarize(errors, ~failed, times_s=times)
                fake.errors[scene, localizer, seed] = (errors[:, 0], errors[:, 1], ~failed)
                record = {
                    **base,
                    "status": "done",
                    "message": "",
                    "metrics": summary,
                    "fit_s": 1.5,
                    "localize_s": float(times.sum()),
                }
                predictions = _prediction_rows(truth, estimates, errors, times)
                store.write_job(store.job_dir(run_dir, job_id), predictions, summary, record)
                records.append(record)
    if metrics_csv:
        store.write_csv(run_dir / store.RUN_METRICS_FILE, store.metrics_table(records))
    manifest = {
        "locbench_version": "0.1.0",
        "created": "2025-01-01T00:00:00Z",
        "command": [
            "locbench",
            "compare",
            "--dataset",
            DATASET,
            "--localizers",
            ",".join([*LOCALIZERS, NEVER_RUN]),
        ],  # fmt: skip
        "dataset": DATASET,
        "scenes": list(SCENES),
        "localizers": {
            name: {"spec": name, "conf": {"seed_offset": 0}} for name in [*LOCALIZERS, NEVER_RUN]
        },
        "seeds": list(seeds),
        "preset": "quick",
        "device": "cpu",
        "machine": {"cpu_count": 2, "platform": "Linux"},
        "versions": {"numpy": np.__version__, "pandas": pd.__version__},
        "jobs": job_ids,
        "wall_s": 12.5,
        "job_s": 60.25,
        "notes": ["lstm_reg: ImageNet weights not found, random initialization"],
    }
    store.write_json(run_dir / store.RUN_FILE, manifest)
    return fake


@pytest.fixture
def make_fake_run():
    """The builder itself, for tests that need several folders or options."""
    return build_run


@pytest.fixture
def fake_run(tmp_path: Path) -> FakeRun:
    return build_run(tmp_path / "run")


@pytest.fixture(scope="session")
def rendered_run(tmp_path_factory: pytest.TempPathFactory) -> FakeRun:
    """One seed, report already rendered: shared by the tests that only read it."""
    from locbench.report import render_report

    fake = build_run(tmp_path_factory.mktemp("rendered") / "run")
    render_report(fake.run_dir)
    return fake


@pytest.fixture
def fake_run_two_seeds(tmp_path: Path) -> FakeRun:
    return build_run(tmp_path / "run2", seeds=(0, 1))

"""Choosing an sfm-sift default on the tuning panel, from rows already measured.

``python -m locbench.benchmarks.tuning --option NAME --hloc PEERS.json --candidate
VALUE=ROWS.json ...`` reads, for each candidate value of one option, the rows of
``locbench bench structure --panel tuning --set NAME=VALUE --json ROWS.json`` and hloc's
rows of ``locbench bench peers --panel tuning --pipelines hloc --json PEERS.json``, and
prints the tables a choice rests on and the choice (runs nothing). The rule:

1. a candidate qualifies when, on every scene of the panel, it meets every target
   against hloc: median translation and rotation error at most hloc's, recall (2 cm,
   2°) at least hloc's, mean time per query at most a third of hloc's (its retrieval
   included), mapping at most half of hloc's;
2. the most accurate qualifying candidate (the lowest mean over scenes of the median
   translation errors) is the reference;
3. the choice is the fastest (total mapping time) qualifying candidate that the paired
   rule cannot tell from the reference on the panel's Average (both 95 % intervals of
   :func:`locbench.run_statistics.average_paired_difference` contain 0), the reference
   itself when none is.

Rows of the test panel are refused: defaults are chosen on the tuning panel only
(docs/benchmarks.md, "Defaults chosen on the tuning panel").
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from locbench.benchmarks.panels import panel
from locbench.benchmarks.structure import read_rows
from locbench.errors import LocbenchError
from locbench.run_statistics import PairedDifference, QueryErrors, average_paired_difference

MAPPING_SHARE = 0.5  # the targets: mapping at most half of hloc's time
QUERY_SHARE = 1 / 3  # per query at most a third of hloc's


@dataclass(frozen=True)
class SceneFigures:
    """One pipeline's figures on one scene.

    Attributes:
        translation_m, rotation_deg: median errors (metres, degrees; failures count).
        recall: the fraction of queries within 2 cm and 2°.
        mapping_s: map building, seconds; query_ms: mean time per query, milliseconds.
        errors: per-query errors, None for hloc (not compared query by query here).
    """

    translation_m: float
    rotation_deg: float
    recall: float
    mapping_s: float
    query_ms: float
    errors: QueryErrors | None = None


@dataclass(frozen=True)
class Candidate:
    """One value of the option, on every scene of the panel (the scenes in panel order)."""

    value: str
    scenes: dict[str, SceneFigures]

    def misses(self, hloc: dict[str, SceneFigures]) -> list[str]:
        """``scene: target`` for every target missed against hloc's figures."""
        out = []
        for scene, ours in self.scenes.items():
            theirs = hloc[scene]
            for target, met in (
                ("median translation", ours.translation_m <= theirs.translation_m),
                ("median rotation", ours.rotation_deg <= theirs.rotation_deg),
                ("recall (2 cm, 2°)", ours.recall >= theirs.recall),
                ("per query", ours.query_ms <= QUERY_SHARE * theirs.query_ms),
                ("mapping", ours.mapping_s <= MAPPING_SHARE * theirs.mapping_s),
            ):
                if not met:
                    out.append(f"{scene}: {target}")
        return out

    @property
    def mean_translation_m(self) -> float:
        return float(np.mean([s.translation_m for s in self.scenes.values()]))

    @property
    def mapping_s(self) -> float:
        return float(sum(s.mapping_s for s in self.scenes.values()))


@dataclass(frozen=True)
class Choice:
    """The rule's outcome (the module docstring).

    Attributes:
        qualifying: the values meeting every target on every scene, in candidate order.
        reference: the most accurate of them (None: none qualifies).
        chosen: the value chosen (None: none qualifies).
        differences: value -> the paired Average of ``value - reference``, for every
            other qualifying value.
    """

    qualifying: tuple[str, ...]
    reference: str | None
    chosen: str | None
    differences: dict[str, PairedDifference]


def within_noise(difference: PairedDifference) -> bool:
    """Both intervals (translation and rotation) contain 0."""
    return (
        difference.low_m <= 0 <= difference.high_m
        and difference.rotation_low_deg <= 0 <= difference.rotation_high_deg
    )


def choose(candidates: Sequence[Candidate], hloc: dict[str, SceneFigures]) -> Choice:
    """The rule (the module docstring) on ``candidates`` against ``hloc``'s figures."""
    qualifying = [c for c in candidates if not c.misses(hloc)]
    if not qualifying:
        return Choice((), None, None, {})
    reference = min(qualifying, key=lambda c: c.mean_translation_m)
    differences = {}
    for candidate in qualifying:
        if candidate is reference:
            continue
        pairs = [(reference.scenes[s].errors, candidate.scenes[s].errors) for s in reference.scenes]
        difference = average_paired_difference(pairs)
        if difference is None:
            raise LocbenchError(
                f"candidate {candidate.value}: its queries are not {reference.value}'s"
            )
        differences[candidate.value] = difference
    tied = [reference]
    tied += [c for c in qualifying if c.value in differences and within_noise(differences[c.value])]
    chosen = min(tied, key=lambda c: c.mapping_s)
    return Choice(tuple(c.value for c in qualifying), reference.value, chosen.value, differences)


def _query_errors(row: dict[str, Any], where: str) -> QueryErrors:
    """A bench structure row's per-query errors, its test walks from its panel's design
    (every walk ``test_frames`` consecutive queries, in order)."""
    name = row["scene"]
    scene = next(
        (s for s in panel(row["panel"]) if name.startswith(f"{s.world}-{s.camera}-")), None
    )
    walks, frames = (scene.test_sequences, scene.test_frames) if scene else (0, 0)
    queries = row.get("queries", [])
    if len(queries) != walks * frames:
        raise LocbenchError(
            f"{where}: scene {name} has {len(queries)} queries, "
            f"not its panel's {walks} walks of {frames}"
        )
    translation = [np.inf if q["translation_m"] is None else q["translation_m"] for q in queries]
    return QueryErrors(
        queries=tuple(f"{i:05d}" for i in range(len(queries))),
        sequences=tuple(str(i // frames) for i in range(len(queries))),
        seeds=(0,),
        errors=np.array([translation], np.float64),
        rotation_errors=np.array([[q["rotation_deg"] for q in queries]], np.float64),
    )


def _read(path: Path, what: str) -> list[dict[str, Any]]:
    """Rows of ``what`` (``structure.read_rows``): at least one, all of the tuning panel,
    none failed."""
    rows = read_rows(path, what)
    if not rows:
        raise LocbenchError(f"{path}: not the rows of {what} (--json)")
    for row in rows:
        if row.get("panel") != "tuning":
            raise LocbenchError(
                f"{path}: scene {row.get('scene')} is not of the tuning panel (panel "
                f"{row.get('panel')!r}): defaults are chosen on the tuning panel only"
            )
        if "failed" in row:
            raise LocbenchError(f"{path}: scene {row['scene']} failed: {row['failed']}")
    return rows


def read_hloc(path: Path) -> dict[str, SceneFigures]:
    """hloc's figures per scene from ``bench peers --json`` rows (its own rows only)."""
    rows = [r for r in _read(path, "a bench peers run") if r.get("pipeline") == "hloc"]
    if not rows:
        raise LocbenchError(f"{path}: no hloc rows (bench peers --pipelines hloc)")
    out = {}
    for r in rows:
        try:
            e = r["locbench_evaluate"]
            out[r["scene"]] = SceneFigures(
                e["median_translation_m"],
                e["median_rotation_deg"],
                e["recall_2cm_2deg"],
                r["mapping_s"],
                r["per_query_ms"] + r["retrieval_ms"],
            )
        except KeyError as exc:
            raise LocbenchError(f"{path}: scene {r.get('scene')} has no {exc}") from None
    return out


def read_candidate(value: str, path: Path, scenes: Sequence[str]) -> Candidate:
    """One candidate from ``bench structure --json`` rows; they must cover ``scenes``."""
    rows = {r.get("scene"): r for r in _read(path, "a bench structure run")}
    if missing := [s for s in scenes if s not in rows]:
        raise LocbenchError(f"{path}: no row for scene {missing[0]} (hloc's rows have it)")
    figures = {}
    for scene in scenes:
        r = rows[scene]
        try:
            figures[scene] = SceneFigures(
                r["median_translation_m"],
                r["median_rotation_deg"],
                r["recall_2cm_2deg"],
                r["mapping_s"],
                r["mean_total_ms"],
                _query_errors(r, str(path)),
            )
        except KeyError as exc:
            raise LocbenchError(f"{path}: scene {scene} has no {exc}") from None
    return Candidate(value, figures)


def _accuracy_cell(figures: SceneFigures) -> str:
    return f"{100 * figures.translation_m:.2f}, {figures.rotation_deg:.3f}"


def _time_cell(figures: SceneFigures, theirs: SceneFigures) -> str:
    mapping = figures.mapping_s / theirs.mapping_s
    query = figures.query_ms / theirs.query_ms
    return f"{figures.mapping_s:.0f} ({mapping:.2f}), {figures.query_ms:.0f} ({query:.2f})"


def markdown(
    option: str, candidates: Sequence[Candidate], hloc: dict[str, SceneFigures], choice: Choice
) -> str:
    """The accuracy and time tables, each candidate's verdict and the choice."""
    head = "| scene | hloc | " + " | ".join(f"{option}={c.value}" for c in candidates) + " |"
    rule = "|---" * (2 + len(candidates)) + "|"
    accuracy, times = [head, rule], [head, rule]
    for scene, theirs in hloc.items():
        ours = [c.scenes[scene] for c in candidates]
        accuracy.append(
            f"| {scene} | {_accuracy_cell(theirs)} | "
            + " | ".join(_accuracy_cell(f) for f in ours)
            + " |"
        )
        times.append(
            f"| {scene} | {theirs.mapping_s:.0f}, {theirs.query_ms:.0f} | "
            + " | ".join(_time_cell(f, theirs) for f in ours)
            + " |"
        )
    lines = ["Median translation (cm) and rotation (°):", "", *accuracy, ""]
    lines += ["Mapping (s) and mean time per query (ms), their ratios to hloc's:", "", *times, ""]
    for c in candidates:
        misses = c.misses(hloc)
        verdict = f"misses {len(misses)}: " + "; ".join(misses) if misses else "meets every target"
        lines.append(f"- {option}={c.value}: {verdict}")
    lines.append("")
    for value, d in choice.differences.items():
        lines.append(
            f"- {option}={value} - {option}={choice.reference}, Average over the scenes: "
            f"{1000 * d.difference_m:+.3f} mm [{1000 * d.low_m:+.3f}, {1000 * d.high_m:+.3f}] "
            f"(p = {d.p_translation:.3f}), {d.rotation_difference_deg:+.4f}° "
            f"[{d.rotation_low_deg:+.4f}, {d.rotation_high_deg:+.4f}] (p = {d.p_rotation:.3f}): "
            + ("within noise" if within_noise(d) else "separated")
        )
    if choice.differences:
        lines.append("")
    if choice.chosen is None:
        lines.append(f"Chosen: none (no value meets every target); {option} stays as it is.")
    else:
        lines.append(
            f"Chosen: {option}={choice.chosen} (the most accurate qualifying value: "
            f"{choice.reference})."
        )
    return "\n".join(lines)


def _candidate_argument(text: str) -> tuple[str, Path]:
    value, sep, path = text.partition("=")
    if not sep or not value or not path:
        raise argparse.ArgumentTypeError(f"expected VALUE=ROWS.json, got {text!r}")
    return value, Path(path)


def main(argv: list[str] | None = None) -> int:
    """Command line entry point; returns the exit status."""
    parser = argparse.ArgumentParser(
        prog="python -m locbench.benchmarks.tuning",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--option", required=True, help="the sfm-sift option the values set")
    parser.add_argument("--hloc", type=Path, required=True, metavar="PEERS.json")
    parser.add_argument(
        "--candidate",
        type=_candidate_argument,
        action="append",
        required=True,
        metavar="VALUE=ROWS.json",
        help="a value and the bench structure rows measured with it (repeat; any order)",
    )
    args = parser.parse_args(argv)
    hloc = read_hloc(args.hloc)
    candidates = [read_candidate(value, path, list(hloc)) for value, path in args.candidate]
    print(markdown(args.option, candidates, hloc, choose(candidates, hloc)))
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except LocbenchError as exc:  # a mistake in the inputs: one line, exit code 2
        print(f"locbench: error: {exc}", file=sys.stderr)
        sys.exit(2)

"""Property-based fuzzing of the kapture loader (the contract of tests/test_fuzz.py).

A small kapture scene (32x24 images, written with the kapture package) is copied and
mutated per example: a line of ``sensors.txt``, ``records_camera.txt`` or
``trajectories.txt`` of either kapture dropped, repeated, swapped, emptied or
commented; a field replaced by NaN, inf, text or nothing; a column added or lost;
spaces around the commas replaced by other whitespace (``\\x0b``, ``\\u2028`` ...:
fields are stripped, lines end at ``\\n`` only); CRLF, a byte-order mark, UTF-16 or a
Latin-1 byte; an image truncated, corrupted or resized; an image recorded in both
kaptures. The load then succeeds and holds exactly the recorded images with the poses
the trajectories give (read here independently), or fails with one DatasetError line
naming a file of the scene.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from kapturedata import write_kapture_scene
from test_fuzz import (
    BAD_NUMBERS,
    BENIGN_NUMBERS,
    SEPARATORS,
    Mutation,
    check_load,
    encode,
    fresh_copy,
    mutate_image,
    record_fuzz_case,
    timed,
)

from locbench.geometry import Pose
from locbench.testing import tiny_scene

pytest.importorskip("kapture", reason="the kapture extra: pip install 'locbench[kapture]'")

KAPTURE_EXAMPLES = 150  # each copies and loads a scene: about 60 ms
FILES = ("sensors.txt", "records_camera.txt", "trajectories.txt")
# the fields that hold numbers, per file (the rest are ids, names and types)
NUMERIC = {
    "sensors.txt": range(4, 10),
    "records_camera.txt": range(0, 1),
    "trajectories.txt": range(0, 9),
}


@pytest.fixture(scope="module")
def base_kapture(tmp_path_factory):
    """The unmutated kapture scene, written once: its root (holding Toy/)."""
    base = tmp_path_factory.mktemp("fuzz-kapture")
    scene = tiny_scene(base / "cambridge", frames=3, size=(32, 24))
    write_kapture_scene(scene, base / "Kapture" / "Toy")
    return base / "Kapture"


def _data(lines: list[str]) -> list[int]:
    return [i for i, line in enumerate(lines) if line.strip() and not line.startswith("#")]


def edit_kapture_lines(draw, lines: list[str], file: str) -> tuple[list[str], str, bool | None]:
    """A random edit of a kapture CSV file: (lines, what, must it load)."""
    out = list(lines)
    data = _data(lines)
    kind = draw(
        st.sampled_from(
            ["drop", "duplicate", "swap", "blank", "comment", "number", "benign-number",
             "truncate", "extra-column", "garbage", "separators"]
        )
    )  # fmt: skip
    i = draw(st.sampled_from(data))
    fields = out[i].split(",")
    if kind == "drop":
        del out[i]
        if file == "records_camera.txt":  # fewer frames; none left is an error
            return out, f"drop line {i + 1}", None if len(data) > 1 else False
        return out, f"drop line {i + 1}", False  # a camera or a pose that a record needs
    if kind == "duplicate":
        out.insert(draw(st.integers(data[0], len(out))), out[i])
        return out, f"duplicate line {i + 1}", False
    if kind == "swap":
        j = draw(st.sampled_from(data))
        out[i], out[j] = out[j], out[i]
        return out, f"swap lines {i + 1} and {j + 1}", True
    if kind in ("blank", "comment"):
        text = draw(st.sampled_from(["", "  ", "\t"])) if kind == "blank" else "# a note, 1, 2"
        out.insert(draw(st.integers(data[0], len(out))), text)
        return out, f"insert {text!r}", True
    if kind == "separators":  # the space after each comma becomes other whitespace
        sep = draw(st.sampled_from([*SEPARATORS, "\t", "   "]))
        out[i] = out[i].replace(", ", "," + sep)
        return out, f"line {i + 1}: {sep!r} after the commas", True
    if kind == "garbage":
        out[i] = draw(st.sampled_from(["x", "1, 2", "seq1 frame", "\u00a0,"]))
        return out, f"line {i + 1} -> {out[i]!r}", False
    if kind == "truncate":
        keep = draw(st.integers(1, len(fields) - 1))
        out[i] = ",".join(fields[:keep])
        return out, f"line {i + 1} cut to {keep} fields", False
    if kind == "extra-column":
        out[i] = out[i] + ", 1"
        return out, f"line {i + 1} + a field", False
    numeric = [k for k in NUMERIC[file] if k < len(fields)]
    k = draw(st.sampled_from(numeric))
    bad = kind == "number"
    fields[k] = " " + draw(st.sampled_from(BAD_NUMBERS if bad else BENIGN_NUMBERS))
    out[i] = ",".join(fields)
    # a benign number may move an image's size or a timestamp, or zero a quaternion
    return out, f"line {i + 1} field {k + 1} -> {fields[k]!r}", False if bad else None


@st.composite
def kapture_mutation(draw, root: Path) -> Mutation:
    folder = root / "Toy"
    part = draw(st.sampled_from(["mapping", "query"]))
    target = draw(st.sampled_from([*FILES, "image", "overlap"]))
    sensors = folder / part / "sensors"
    if target == "image":
        image = draw(st.sampled_from(sorted(sensors.rglob("*.png"))))
        what, loads = mutate_image(draw, image)
        return Mutation(what, str(image.relative_to(root)), loads)
    if target == "overlap":  # a mapping image's path recorded by the query kapture too
        mapping = (folder / "mapping" / "sensors" / "records_camera.txt").read_text()
        name = mapping.splitlines()[_data(mapping.splitlines())[0]].split(",")[2].strip()
        path = folder / "query" / "sensors" / "records_camera.txt"
        with open(path, "a", encoding="utf-8") as handle:
            handle.write(f"99999, seq3, {name}\n")
        return Mutation(f"{name} recorded by both", str(path.relative_to(root)), False)
    path = sensors / target
    lines, what, loads = edit_kapture_lines(draw, path.read_text().splitlines(), target)
    data, encoding, readable = encode(draw, lines)
    path.write_bytes(data)
    if not readable:
        loads = False
    return Mutation(" ".join(filter(None, [what, encoding])), str(path.relative_to(root)), loads)


def _rows(path: Path) -> list[list[str]]:
    """A kapture CSV file's data rows, read independently of locbench (kapture's rule)."""
    text = path.read_bytes().decode("utf-8-sig").replace("\r\n", "\n")
    lines = [line for line in text.split("\n") if line.strip() and not line.startswith("#")]
    return [[field.strip() for field in line.split(",")] for line in lines]


def check_kapture_scene(scene, root: Path) -> None:
    for part, frames in (("mapping", scene.train_frames), ("query", scene.test_frames)):
        sensors = root / "Toy" / part / "sensors"
        records = {(int(t), s): name for t, s, name in _rows(sensors / "records_camera.txt")}
        poses = {
            (int(r[0]), r[1]): np.array(r[2:], dtype=np.float64)
            for r in _rows(sensors / "trajectories.txt")
        }  # noqa: E501
        assert sorted(f.name for f in frames) == sorted(records.values())
        keys = {name: key for key, name in records.items()}
        for frame in frames:
            values = poses[keys[frame.name]]
            expected = Pose.from_quat_t(values[:4] / np.linalg.norm(values[:4]), values[4:])
            np.testing.assert_allclose(frame.cam_from_world.matrix(), expected.matrix(), atol=1e-9)
        for sequence in scene.train if part == "mapping" else scene.test:
            stamps = [keys[f.name][0] for f in sequence]
            assert stamps == sorted(stamps)  # each camera's records in timestamp order


@pytest.mark.filterwarnings("ignore")  # PIL's warnings about damaged PNGs
def test_kapture_loader_keeps_the_contract(base_kapture):
    @timed
    @settings(max_examples=KAPTURE_EXAMPLES)
    @given(st.data())
    def case(data):
        root = fresh_copy(base_kapture)
        try:
            mutation = data.draw(kapture_mutation(root))
            outcome = check_load("kapture", "Toy", root, mutation, check_kapture_scene)
            record_fuzz_case("kapture loader", outcome)
        finally:
            shutil.rmtree(root.parent, ignore_errors=True)

    case()

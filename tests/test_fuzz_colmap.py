"""Property-based fuzzing of the COLMAP loader (``--dataset colmap``), as tests/test_fuzz.py
does for Cambridge and 7-Scenes, with its mutations and its contract.

A small COLMAP project (the fuzz suite's 32x24 Toy scene with a pycolmap text model in
COLMAP 3.x's layout, without rigs and frames) is written once; every example copies it
and mutates one thing: a line of ``train.txt`` / ``test.txt`` (dropped, repeated,
swapped, garbage, an extra column, CRLF, a byte-order mark, UTF-16, Latin-1), a number
of the model's ``images.txt`` or ``cameras.txt``, two images' pose lines swapped, the
(empty) POINTS2D lines after some image lines left out, a
training image listed for testing as well, a listed image the model lacks, or an image
file (truncated, corrupted, resized, emptied). The load then succeeds with exactly the
listed frames at the poses ``images.txt`` gives (read here independently), or fails with
one line naming a file of the scene.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from colmapdata import write_colmap_project
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from test_fuzz import (
    BAD_NUMBERS,
    BENIGN_NUMBERS,
    SIZE,
    Edit,
    Mutation,
    _lines,
    check_load,
    edit_lines,
    encode,
    fresh_copy,
    mutate_image,
    record_fuzz_case,
    timed,
)
from testdata import write_cambridge_scene

from locbench.cameras import PinholeCamera
from locbench.datasets import get_dataset
from locbench.datasets.colmap import read_colmap_results
from locbench.errors import DatasetError

COLMAP_EXAMPLES = 250  # loader calls: ~40 ms each (a copy, pycolmap, 12 PNG headers)
MODEL = "Toy/sparse/0"


@pytest.fixture(scope="module")
def colmap_root(tmp_path_factory):
    """The unmutated COLMAP project's dataset root, written once."""
    root = tmp_path_factory.mktemp("fuzz-colmap")
    fixture = write_cambridge_scene(root / "Cambridge", "Toy", frames=3, size=SIZE)
    camera = PinholeCamera.from_fov(*SIZE, 60.0)
    (root / "Cambridge" / "Toy" / "cameras.txt").write_text(camera.to_colmap_line() + "\n")
    scene = get_dataset("cambridge").load_scene(fixture.root, "Toy")
    project = write_colmap_project(scene, root / "Colmap" / "Toy", "txt")
    # COLMAP 3.x's layout (as hloc distributes its models): images.txt holds the poses
    for name in ("rigs.txt", "frames.txt"):
        (project / "sparse" / "0" / name).unlink()
    return root / "Colmap"


def list_loads(edit: Edit, remaining: int) -> bool | None:
    """Must an image list with this edit load? (``remaining``: listed lines left)"""
    if edit.kind in ("duplicate", "extra-column"):
        return False
    if edit.kind == "drop":
        return None if remaining else False
    if edit.kind in ("garbage", "number", "benign-number", "truncate"):
        return None  # "#" is a comment (a dropped line); another name is not in the model
    return True  # swap, blank, separators (a one-field line has none)


def pose_lines(lines: list[str]) -> list[int]:
    """Indices of the image lines of an images.txt (each followed by its points line)."""
    out, skip = [], False
    for i, line in enumerate(lines):
        if skip:
            skip = False
        elif line.strip() and not line.lstrip().startswith("#"):
            out.append(i)
            skip = True
    return out


@st.composite
def model_mutation(draw, root):
    """A number of images.txt or cameras.txt replaced, two pose lines swapped, or the
    POINTS2D lines after some image lines left out."""
    target = draw(st.sampled_from(["images.txt", "cameras.txt"]))
    path = root / MODEL / target
    lines = _lines(path)[:-1]
    if target == "cameras.txt":
        i = len(lines) - 1
        first_field = 2  # width, height, parameters
    else:
        i = draw(st.sampled_from(pose_lines(lines)))
        first_field = 1  # qw ... tz
    fields = lines[i].split()
    last = len(fields) - 1 if target == "cameras.txt" else 7
    kind = draw(st.sampled_from(["number", "swap", "points"])) if target == "images.txt" else ""
    if kind == "points":  # POINTS2D lines left out (COLMAP would read the next image's)
        images = pose_lines(lines)
        dropped = set(draw(st.sampled_from([images, images[:1], images[1:2]])))
        lines = [line for k, line in enumerate(lines) if k - 1 not in dropped]
        what, loads = f"no POINTS2D line after image line(s) {sorted(dropped)}", False
    elif kind == "swap":
        j = draw(st.sampled_from(pose_lines(lines)))
        lines[i], lines[j] = lines[j], lines[i]
        what, loads = f"swap {target} lines {i + 1} and {j + 1}", True
    else:
        k = draw(st.integers(first_field, last))
        bad = draw(st.booleans())
        fields[k] = draw(st.sampled_from(BAD_NUMBERS if bad else BENIGN_NUMBERS))
        lines[i] = " ".join(fields)
        what = f"{target} line {i + 1} field {k + 1} -> {fields[k]!r}"
        loads = False if bad else None
    data, encoding, readable = encode(draw, lines)
    path.write_bytes(data)
    return Mutation(
        " ".join(filter(None, [what, encoding])), f"{MODEL}/{target}", loads and readable
    )


@st.composite
def colmap_mutation(draw, root) -> Mutation:
    folder = root / "Toy"
    target = draw(
        st.sampled_from(["train.txt", "test.txt", "image", "overlap", "missing", "model"])
    )
    if target == "image":
        image = draw(st.sampled_from(sorted((folder / "images").rglob("*.png"))))
        what, loads = mutate_image(draw, image)
        return Mutation(what, str(image.relative_to(root)), loads)
    if target == "model":
        return draw(model_mutation(root))
    if target in ("overlap", "missing"):
        name = draw(st.sampled_from(_lines(folder / "train.txt")[:-1]))
        if target == "missing":
            name = name.replace("frame", "frame9")
        with open(folder / "test.txt", "a", encoding="utf-8") as handle:
            handle.write(name + "\n")
        return Mutation(f"{name} added to the test list ({target})", "Toy/test.txt", False)
    path = folder / target
    lines, edit = edit_lines(draw, _lines(path)[:-1], 0)
    remaining = sum(1 for x in lines if x.strip() and not x.lstrip().startswith("#"))
    loads = list_loads(edit, remaining)
    data, encoding, readable = encode(draw, lines)
    path.write_bytes(data)
    loads = loads if readable else False
    return Mutation(" ".join(filter(None, [str(edit), encoding])), f"Toy/{target}", loads)


def model_poses(path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """name -> (R, t) from images.txt, read independently of the loader."""
    lines = _lines(path)
    out = {}
    for i in pose_lines(lines):
        fields = lines[i].split()
        q_wxyz = np.array([float(v) for v in fields[1:5]])
        rotation = Rotation.from_quat([*q_wxyz[1:], q_wxyz[0]]).as_matrix()
        out[fields[9]] = (rotation, np.array([float(v) for v in fields[5:8]]))
    return out


def check_colmap_scene(scene, root) -> None:
    folder = root / "Toy"
    poses = model_poses(folder / "sparse" / "0" / "images.txt")
    for split, frames in (("train", scene.train_frames), ("test", scene.test_frames)):
        listed = [line.split()[0] for line in _lines(folder / f"{split}.txt") if line.split()]
        listed = [name for name in listed if not name.startswith("#")]
        assert sorted(f.name for f in frames) == sorted(listed)
        for frame in frames:
            rotation, translation = poses[frame.name]
            np.testing.assert_allclose(frame.cam_from_world.R, rotation, atol=1e-9)
            np.testing.assert_allclose(frame.cam_from_world.t, translation, atol=1e-12)


@pytest.mark.filterwarnings("ignore")  # PIL's warnings about damaged PNGs
def test_colmap_loader_keeps_the_contract(colmap_root):
    @timed
    @settings(max_examples=COLMAP_EXAMPLES)
    @given(st.data())
    def case(data):
        root = fresh_copy(colmap_root)
        try:
            mutation = data.draw(colmap_mutation(root))
            outcome = check_load("colmap", "Toy", root, mutation, check_colmap_scene)
            record_fuzz_case("colmap loader", outcome)
            if "POINTS2D" in mutation.what:  # read as results, no image may be lost either
                with pytest.raises(DatasetError, match=r"images\.txt:\d+: "):
                    read_colmap_results(root / MODEL)
        finally:
            shutil.rmtree(root.parent, ignore_errors=True)

    case()

"""Property-based fuzzing of the dataset loaders and the CLI (issue 12).

Small Cambridge- and 7-Scenes-format scenes (32x24 images) are written once, then
every example copies one, mutates it (lines dropped, repeated or swapped; a number
replaced by NaN, inf, text or nothing; the header broken; CRLF, UTF-16 or Latin-1;
image bytes truncated or corrupted; an image of another size; an image name leaving the
scene folder, its image copied there; a line longer than the reader's cap, without a
line end) and checks the contract:

- the load succeeds and accounts for every listed frame: the scene holds exactly the
  frames the mutated files list (minus those dropped for a broken label, which the scene
  names), with the poses those files give; or
- it fails with a DatasetError that names a file of the scene.

A few examples run ``locbench compare --localizers mean-pose`` as a subprocess into a
folder that holds an earlier run: it exits 0 with every test frame scored, or exits 2
with one ``locbench: error:`` line naming a file, no traceback, and the earlier run's
files byte-for-byte unchanged.

"Valid" for a mutated scene: a CRLF or byte-order-marked file loads identically, and
so does one whose fields are separated by a character ``str.splitlines`` would end the
line at (\\x0b, \\x0c, \\u2028 ...: lines end at \\n only); a swapped or dropped
data line is still a valid scene (fewer frames for a drop); a repeated line, a
NaN/inf/text/empty number, 1_0, 1e200 (beyond 1e12), a broken header, a UTF-16 file, a
Latin-1 byte, a truncated header of an image or an image of another size is an error.
Corrupt pixels behind a valid header load (pixels are decoded only by localizers that
read them; mean-pose does not).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from snapshots import snapshot
from testdata import (
    record_fuzz_case,
    timed_fuzz,
    write_cambridge_scene,
    write_seven_scenes,
)

from locbench import store
from locbench.datasets import get_dataset
from locbench.datasets.cambridge import HEADER
from locbench.errors import DatasetError, LocbenchError
from locbench.geometry import Pose

settings.register_profile(
    "locbench-fuzz",
    max_examples=150,
    derandomize=True,  # the same cases on every run and machine
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("locbench-fuzz")
CAMBRIDGE_EXAMPLES, SEVEN_SCENES_EXAMPLES = 1000, 800  # loader calls: milliseconds each
CLI_EXAMPLES = 8  # each is a subprocess of a few seconds
SIZE = (32, 24)
BAD_NUMBERS = ["nan", "NaN", "inf", "-inf", "1e400", "x", "", "1,5", "0x10", "1_0", "1e200"]
# Line ends other than \n that str.splitlines knows; inside a line they are whitespace.
SEPARATORS = ["\x0b", "\x0c", "\x1c", "\x85", "\u2028"]
BENIGN_NUMBERS = ["0", "-0.0", "1e-3", "12.5"]


@pytest.fixture(scope="module")
def base_scenes(tmp_path_factory):
    """The unmutated scenes, written once: (cambridge root, 7-Scenes root)."""
    root = tmp_path_factory.mktemp("fuzz-base")
    cambridge = root / "Cambridge"
    fixture = write_cambridge_scene(cambridge, "Toy", frames=3, size=SIZE)
    names = [*fixture.train, *fixture.test]
    rows = [f"{n} 40 1 0 0 0 0 0 0 0 0" for n in names]  # intrinsics given: no warning
    (cambridge / "Toy" / "reconstruction.nvm").write_text(
        "NVM_V3\n\n" + f"{len(rows)}\n" + "\n".join(rows) + "\n"
    )
    seven = root / "7Scenes"
    write_seven_scenes(seven, "chess", train=(1, 2), test=(3,), frames=2, size=SIZE)
    return cambridge, seven


def fresh_copy(source: Path) -> Path:
    """A copy of a dataset root in a new temporary folder; the caller removes its parent."""
    target = Path(tempfile.mkdtemp(prefix="locbench-fuzz-"))
    shutil.copytree(source, target / source.name)
    return target / source.name


# -- mutations ---------------------------------------------------------------------


@dataclass
class Mutation:
    """What was done, to which file, and whether the result must load (True), must fail
    (False) or may do either (None; a success is then checked against the files)."""

    what: str
    path: str  # relative to the dataset root
    loads: bool | None


@dataclass
class Edit:
    """One line-level edit: ``kind``, the line (0-based) and field it touched, the value."""

    kind: str
    line: int = -1
    other: int = -1
    field: int = -1
    value: str = ""
    bad: bool = False

    def __str__(self) -> str:
        parts = [self.kind, f"line {self.line + 1}"]
        if self.other >= 0:
            parts.append(f"and {self.other + 1}")
        if self.field >= 0:
            parts.append(f"field {self.field + 1} -> {self.value!r}")
        elif self.value:
            parts.append(f"-> {self.value!r}")
        return " ".join(parts)


LINE_EDITS = ["drop", "duplicate", "swap", "blank", "number", "benign-number", "truncate",
              "header", "extra-column", "garbage", "separators"]  # fmt: skip


def edit_lines(draw, lines: list[str], first_data: int) -> tuple[list[str], Edit]:
    """A random line-level edit of a text file whose data lines start at ``first_data``."""
    out = list(lines)
    kind = draw(st.sampled_from(LINE_EDITS))
    if kind == "header" and first_data > 0:
        i = draw(st.integers(0, first_data - 1))
        out[i] = draw(st.sampled_from(["", "Visual Landmark Dataset V2", out[i] + " x", "#"]))
        return out, Edit("header", i, value=out[i], bad=out[i] != lines[i])
    if kind == "header":
        kind = "garbage"
    i = draw(st.sampled_from(range(first_data, len(lines))))
    if kind == "drop":
        del out[i]
        return out, Edit(kind, i)
    if kind == "duplicate":
        out.insert(draw(st.integers(first_data, len(out))), out[i])
        return out, Edit(kind, i)
    if kind == "swap":
        j = draw(st.sampled_from(range(first_data, len(lines))))
        out[i], out[j] = out[j], out[i]
        return out, Edit(kind, i, other=j)
    if kind == "separators":  # the fields of a line separated by a splitlines() line end
        sep = draw(st.sampled_from(SEPARATORS))
        out[i] = out[i].replace(" ", sep).replace("\t", sep)
        return out, Edit(kind, i, value=sep)
    if kind == "blank":
        out.insert(draw(st.integers(first_data, len(out))), draw(st.sampled_from(["", "  ", "\t"])))
        return out, Edit(kind, i)
    if kind == "garbage":
        out[i] = draw(st.sampled_from(["x", "seq1 frame", "1 2 3", "#", "\u00a0"]))
        # a line of whitespace (str.split's, NBSP included) is a dropped line
        return out, Edit(kind if out[i].strip() else "drop", i, value=out[i], bad=True)
    fields = out[i].split()
    if kind == "truncate":
        keep = draw(st.integers(0, max(len(fields) - 1, 0)))
        out[i] = " ".join(fields[:keep])
        return out, Edit(kind if keep else "drop", i, value=out[i], bad=True)
    if kind == "extra-column":
        out[i] = out[i] + " 1"
        return out, Edit(kind, i, value=out[i], bad=True)
    numeric = [k for k, f in enumerate(fields) if _is_number(f)]
    if not numeric:  # e.g. "sequence1": replace the whole line instead
        out[i] = draw(st.sampled_from(BAD_NUMBERS[:6]))
        return out, Edit("garbage", i, value=out[i], bad=True)
    k = draw(st.sampled_from(numeric))
    bad = kind == "number"
    fields[k] = draw(st.sampled_from(BAD_NUMBERS if bad else BENIGN_NUMBERS))
    out[i] = " ".join(fields)
    return out, Edit(kind, i, field=k, value=fields[k], bad=bad)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def encode(draw, lines: list[str]) -> tuple[bytes, str, bool]:
    """The file's bytes: UTF-8 with LF (mostly), CRLF, a BOM, UTF-16 or a Latin-1 byte;
    and whether the encoding is one the loaders read (UTF-8, optional BOM, any line end)."""
    text = "\n".join(lines) + "\n"
    kind = draw(st.sampled_from(["utf-8"] * 6 + ["crlf", "bom", "utf-16", "latin-1"]))
    if kind == "crlf":
        return text.replace("\n", "\r\n").encode(), "CRLF", True
    if kind == "bom":
        return b"\xef\xbb\xbf" + text.encode(), "UTF-8 BOM", True
    if kind == "utf-16":
        return text.encode("utf-16"), "UTF-16", False
    if kind == "latin-1":
        latin = (text.rstrip("\n") + " \u00e9\n").encode("latin-1", errors="replace")
        return latin, "Latin-1 byte", False
    return text.encode(), "", True


def mutate_image(draw, path: Path) -> tuple[str, bool | None]:
    data = path.read_bytes()
    kind = draw(st.sampled_from(["truncate", "corrupt", "resize", "empty"]))
    if kind == "truncate":
        keep = draw(st.integers(0, len(data) - 1))
        path.write_bytes(data[:keep])
        # without the PNG signature (8 bytes) and the whole IHDR chunk (25) no size is read
        return f"truncate image to {keep} bytes", False if keep < 33 else None
    if kind == "corrupt":
        at = draw(st.integers(0, len(data) - 1))
        flipped = bytes([data[at] ^ draw(st.integers(1, 255))])
        path.write_bytes(data[:at] + flipped + data[at + 1 :])
        return f"flip byte {at} of the image", None
    if kind == "empty":
        path.write_bytes(b"")
        return "empty image", False
    w, h = draw(st.sampled_from([(SIZE[0] + 2, SIZE[1]), (SIZE[0], SIZE[1] - 4), (16, 12)]))
    cv2.imwrite(str(path), np.zeros((h, w, 3), np.uint8))
    return f"image resized to {w}x{h}", False


def cambridge_split_loads(edit: Edit, remaining: int) -> bool | None:
    """Must a Cambridge split file with this edit load? (``remaining``: data lines left)"""
    if edit.kind == "header":
        return not edit.bad
    if edit.kind in ("duplicate", "extra-column", "number", "truncate", "garbage"):
        return False
    if edit.kind == "drop":
        return None if remaining else False  # dropping the last frame leaves none
    if edit.kind == "benign-number":
        return None  # a quaternion entry may now be off unit (warned) or a label absurd
    return True  # swap, blank


def nvm_loads(edit: Edit) -> bool | None:
    """Must a reconstruction.nvm with this edit load? (fields: name f q(4) c(3) k1 0)"""
    if edit.kind in ("extra-column", "truncate") or (edit.kind == "number" and not edit.value):
        return False  # not 11 columns
    if edit.kind == "number" and edit.field in (1, 9):
        return False  # focal or k1 not a finite number
    if edit.kind == "benign-number" and edit.field == 1 and float(edit.value) <= 0:
        return False  # focal 0
    if edit.kind in ("number", "benign-number", "swap", "separators"):
        return True  # other columns are not used; names are looked up, not ordered
    if edit.kind == "drop":
        return False  # a listed image without its camera, or a line short of the count
    return None  # an added line shifts the camera count's reach


def pose_file_loads(edit: Edit) -> bool | None:
    """Must a 7-Scenes .pose.txt with this edit load?"""
    if edit.kind == "swap":
        return edit.line == edit.other  # swapped rows: a reflection or a bad bottom row
    if edit.kind == "benign-number":
        return None  # a translation entry is fine, a rotation entry breaks orthonormality
    return edit.kind in ("blank", "separators")  # else a row too few or too many, or not a number


def seven_split_loads(edit: Edit, remaining: int) -> bool | None:
    """Must a 7-Scenes split file with this edit load? (``remaining``: lines left)"""
    if edit.kind in ("duplicate", "extra-column", "number", "garbage", "truncate"):
        return False
    if edit.kind == "drop":
        return None if remaining else False
    return True  # swap, blank


# Paths from the scene folder (root/Toy) to root's parent's outside/IMAGE, in the forms
# a split file could write them.
ESCAPES = ["../../outside/{base}", "{folder}/../../../outside/{base}", "./../../outside/{base}",
           "{absolute}"]  # fmt: skip


def escape_name(draw, split: Path, root: Path) -> str:
    """A data line of a Cambridge split renamed to a path leaving the scene folder, and
    the image copied to where that path leads (so that only the name can refuse it)."""
    lines = split.read_text(encoding="utf-8").splitlines()
    i = draw(st.integers(len(HEADER), len(lines) - 1))
    name, *values = lines[i].split()
    base = Path(name).name
    outside = root.parent / "outside" / base
    outside.parent.mkdir(exist_ok=True)
    shutil.copyfile(split.parent / name, outside)
    form = draw(st.sampled_from(ESCAPES))
    escaped = form.format(base=base, folder=name.split("/")[0], absolute=outside)
    assert (split.parent / escaped).resolve() == outside.resolve()
    lines[i] = " ".join([escaped, *values])
    split.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return f"line {i + 1} names {escaped}"


def append_huge_line(path: Path) -> None:
    """A line of NUL bytes one byte longer than the reader's cap, without a line end,
    after the file's lines (sparse: nothing is written to disk)."""
    from locbench.textfile import MAX_LINE_BYTES

    size = path.stat().st_size
    with open(path, "r+b") as handle:
        handle.truncate(size + MAX_LINE_BYTES + 1)


@st.composite
def cambridge_mutation(draw, root: Path) -> Mutation:
    folder = root / "Toy"
    target = draw(
        st.sampled_from(
            ["dataset_train.txt", "dataset_test.txt", "image", "nvm", "overlap", "escape", "huge"]
        )
    )
    if target == "image":
        image = draw(st.sampled_from(sorted(folder.rglob("*.png"))))
        what, loads = mutate_image(draw, image)
        return Mutation(what, str(image.relative_to(root)), loads)
    if target in ("escape", "huge"):
        split = draw(st.sampled_from(["dataset_train.txt", "dataset_test.txt"]))
        if target == "escape":  # a name leaving the scene folder, its image there to be read
            return Mutation(escape_name(draw, folder / split, root), f"Toy/{split}", False)
        append_huge_line(folder / split)  # no line end within the reader's cap
        return Mutation("a line longer than the cap, no line end", f"Toy/{split}", False)
    if target == "overlap":  # a training image listed in the test split as well
        train = (folder / "dataset_train.txt").read_text().splitlines()[len(HEADER) :]
        line = draw(st.sampled_from(train))
        with open(folder / "dataset_test.txt", "a", encoding="utf-8") as handle:
            handle.write(line + "\n")
        return Mutation(f"{line.split()[0]} also in the test split", "Toy/dataset_test.txt", False)
    name = "reconstruction.nvm" if target == "nvm" else target
    path = folder / name
    lines = path.read_text(encoding="utf-8").splitlines()
    first = 3 if target == "nvm" else len(HEADER)
    lines, edit = edit_lines(draw, lines, first)
    if target == "nvm":
        loads = nvm_loads(edit)
    else:
        loads = cambridge_split_loads(edit, sum(1 for x in lines[first:] if x.strip()))
    data, encoding, readable = encode(draw, lines)
    path.write_bytes(data)
    if not readable and target != "nvm":  # the nvm reader replaces undecodable bytes
        loads = False
    elif not readable:
        loads = None
    return Mutation(" ".join(filter(None, [str(edit), encoding])), f"Toy/{name}", loads)


@st.composite
def seven_mutation(draw, root: Path) -> Mutation:
    folder = root / "chess"
    target = draw(st.sampled_from(["TrainSplit.txt", "TestSplit.txt", "pose", "image", "rigid"]))
    if target == "image":
        image = draw(st.sampled_from(sorted(folder.rglob("*.color.png"))))
        what, loads = mutate_image(draw, image)
        return Mutation(what, str(image.relative_to(root)), loads)
    if target in ("pose", "rigid"):
        path = draw(st.sampled_from(sorted(folder.rglob("*.pose.txt"))))
    else:
        path = folder / target
    lines = path.read_text(encoding="utf-8").splitlines()
    if target == "rigid":  # a matrix that is a rotation only after projection, or sheared
        matrix = np.array([line.split() for line in lines], dtype=np.float64)
        kind = draw(st.sampled_from(["scale", "shear", "bottom"]))
        if kind == "scale":
            matrix[:3, :3] *= draw(st.sampled_from([1.03, 0.97, 1.01]))
        elif kind == "shear":
            matrix[:3, :3] = matrix[:3, :3] @ np.array([[1, 0.05, 0], [0, 1, 0], [0, 0, 1]])
        else:
            matrix[3, draw(st.integers(0, 2))] = 0.25
        lines = [" ".join(f"{v:.17g}" for v in row) for row in matrix]
        edit, loads = Edit(kind, 0), False
    else:
        lines, edit = edit_lines(draw, lines, 0)
        if target == "pose":
            loads = pose_file_loads(edit)
        else:
            loads = seven_split_loads(edit, sum(1 for x in lines if x.strip()))
    data, encoding, readable = encode(draw, lines)
    path.write_bytes(data)
    if not readable:
        loads = False
    return Mutation(
        " ".join(filter(None, [str(edit), encoding])), str(path.relative_to(root)), loads
    )


# -- the contract ------------------------------------------------------------------


def _lines(path: Path) -> list[str]:
    """A file's lines as sed counts them (\\n, CRLF accepted), independently of locbench."""
    return path.read_bytes().decode("utf-8-sig").replace("\r\n", "\n").split("\n")


def listed_cambridge(path: Path) -> list[tuple[str, np.ndarray]]:
    """(name, centre) of every data line, read independently of the loader."""
    lines = _lines(path)[len(HEADER) :]
    out = []
    for line in lines:
        if line.strip():
            fields = line.split()
            out.append((fields[0], np.array([float(x) for x in fields[1:4]])))
    return out


def check_cambridge_scene(scene, root: Path) -> None:
    folder = root / "Toy"
    for split, frames in (("train", scene.train_frames), ("test", scene.test_frames)):
        listed = listed_cambridge(folder / f"dataset_{split}.txt")
        dropped = set(scene.dropped_frames.get(split, ()))
        kept = [(n, c) for n, c in listed if n not in dropped]
        assert sorted(f.name for f in frames) == sorted(n for n, _ in kept)
        assert len(frames) + len(dropped) == len(listed)  # every listed frame accounted for
        centres = dict(kept)
        for frame in frames:
            np.testing.assert_allclose(frame.cam_from_world.centre, centres[frame.name], atol=1e-6)


def check_seven_scene(scene, root: Path) -> None:
    folder = root / "chess"
    for split, sequences in (("Train", scene.train), ("Test", scene.test)):
        lines = _lines(folder / f"{split}Split.txt")
        listed = [f"seq-{int(line.strip()[8:]):02d}" for line in lines if line.strip()]
        assert [s.name for s in sequences] == listed
        for sequence in sequences:
            images = sorted((folder / sequence.name).glob("frame-*.color.png"))
            assert [f.image_path for f in sequence] == images
            for frame in sequence:
                pose_file = Path(str(frame.image_path).replace(".color.png", ".pose.txt"))
                rows = pose_file.read_bytes().decode("utf-8-sig").split()
                world_from_cam = np.array(rows, dtype=np.float64).reshape(4, 4)
                expected = Pose.from_world_from_cam_matrix(world_from_cam)
                np.testing.assert_allclose(frame.cam_from_world.centre, expected.centre, atol=1e-9)


def check_load(dataset: str, scene_name: str, root: Path, mutation: Mutation, check) -> str:
    try:
        scene = get_dataset(dataset).load_scene(root, scene_name)
    except DatasetError as exc:
        message = str(exc)
        assert mutation.loads is not True, f"{mutation}: must load, got: {message}"
        assert "\n" not in message
        assert str(root / scene_name) in message, f"{mutation}: names no file: {message}"
        return "error"
    assert mutation.loads is not False, f"{mutation}: must fail, but loaded"
    check(scene, root)
    return "loaded"


def timed(test):
    """Record the test's wall time for the session summary (tests/conftest.py)."""

    def wrapper(*args, **kwargs):
        with timed_fuzz(test.__name__):
            return test(*args, **kwargs)

    wrapper.__name__ = test.__name__
    return wrapper


@pytest.mark.filterwarnings("ignore")  # PIL's warnings about damaged PNGs
def test_cambridge_loader_keeps_the_contract(base_scenes):
    @timed
    @settings(max_examples=CAMBRIDGE_EXAMPLES)
    @given(st.data())
    def case(data):
        root = fresh_copy(base_scenes[0])
        try:
            mutation = data.draw(cambridge_mutation(root))
            outcome = check_load("cambridge", "Toy", root, mutation, check_cambridge_scene)
            record_fuzz_case("cambridge loader", outcome)
        finally:
            shutil.rmtree(root.parent, ignore_errors=True)

    case()


@pytest.mark.filterwarnings("ignore")
def test_seven_scenes_loader_keeps_the_contract(base_scenes):
    @timed
    @settings(max_examples=SEVEN_SCENES_EXAMPLES)
    @given(st.data())
    def case(data):
        root = fresh_copy(base_scenes[1])
        try:
            mutation = data.draw(seven_mutation(root))
            outcome = check_load("7scenes", "chess", root, mutation, check_seven_scene)
            record_fuzz_case("7scenes loader", outcome)
        finally:
            shutil.rmtree(root.parent, ignore_errors=True)

    case()


def test_cli_keeps_the_contract(base_scenes, tmp_path):
    from test_cli import locbench

    earlier = tmp_path / "earlier"
    out = locbench(
        "-q", "compare", "--dataset", "cambridge", "--root", base_scenes[0],
        "--localizers", "mean-pose", "--out", earlier, "--workdir", tmp_path / "cache",
    )  # fmt: skip
    assert out.returncode == 0, out.stderr

    @timed
    @settings(max_examples=CLI_EXAMPLES)
    @given(st.data())
    def case(data):
        root = fresh_copy(base_scenes[0])
        run_dir = root.parent / "run"
        try:
            mutation = data.draw(cambridge_mutation(root))
            shutil.copytree(earlier, run_dir)
            before = snapshot(run_dir)
            result = locbench(
                "-q", "compare", "--dataset", "cambridge", "--root", root,
                "--localizers", "mean-pose", "--out", run_dir, "--workdir", tmp_path / "cache",
            )  # fmt: skip
            assert "Traceback" not in result.stderr, (mutation, result.stderr)
            if result.returncode == 2:
                assert mutation.loads is not True, (mutation, result.stderr)
                lines = result.stderr.strip().splitlines()
                errors = [line for line in lines if line.startswith("locbench: error: ")]
                assert len(errors) == 1 and lines[-1] == errors[0], (mutation, result.stderr)
                # the loader's own warnings (a non-unit quaternion, a dropped label) may
                # precede it; nothing else may
                others = [line for line in lines if line not in errors]
                assert all("quaternion norm" in o or "dropped" in o for o in others), lines
                assert str(root / "Toy") in errors[0], (mutation, errors[0])
                assert snapshot(run_dir) == before, mutation  # the earlier run is untouched
                record_fuzz_case("cli", "error")
            else:
                assert result.returncode == 0, (mutation, result.returncode, result.stderr)
                assert mutation.loads is not False, (mutation, result.stderr)
                import pandas as pd

                scene = get_dataset("cambridge").load_scene(root, "Toy")
                metrics = pd.read_csv(run_dir / "metrics.csv")
                assert list(metrics["queries"]) == [len(scene.test_frames)]
                record_fuzz_case("cli", "ran")
        finally:
            shutil.rmtree(root.parent, ignore_errors=True)

    case()


# -- results sources (locbench evaluate) ------------------------------------------------

RESULTS_EXAMPLES = 60  # each an evaluate call in this process: tens of milliseconds
# How a results file reaches --predictions: a regular file (mutated or not), or a source
# that must be refused in one line naming it: a pipe (read once, its second reading
# empty), a FIFO without a writer (open() would block), a device (/dev/zero never
# ends, /dev/null is empty), an empty file, a file with a line beyond the reader's cap.
SOURCES = ["file"] * 4 + ["pipe", "fifo", "/dev/zero", "/dev/null", "empty", "huge"]


def results_source(draw, folder: Path, text: str) -> tuple[Path, str, list[int]]:
    """(the path to give, the source's kind, file descriptors to close afterwards)."""
    kind = draw(st.sampled_from(SOURCES))
    path = folder / "results.txt"
    if kind in ("/dev/zero", "/dev/null"):
        return Path(kind), kind, []
    if kind == "pipe":  # a few lines: they fit the pipe's buffer, so the write returns
        read_end, write_end = os.pipe()
        os.write(write_end, text.encode())
        os.close(write_end)
        return Path(f"/dev/fd/{read_end}"), kind, [read_end]
    if kind == "fifo":
        os.mkfifo(path)
        return path, kind, []
    path.write_text("" if kind == "empty" else text, encoding="utf-8")
    if kind == "huge":
        append_huge_line(path)
    return path, kind, []


def test_results_sources_keep_the_contract(base_scenes):
    """``locbench evaluate`` of a results file, mutated as the dataset files are, and
    given as a file, a pipe, a FIFO, a device, empty, or with a line beyond the cap:
    scored with exactly the poses the file lists and its sha256 recorded, or one
    LocbenchError line naming it and no run folder; never blocked."""
    from locbench.evaluate import EvaluateConfig, evaluate
    from locbench.results import format_pose_lines
    from locbench.textfile import check_not_special

    # A FIFO that was opened would block this process, and /dev/zero read would fill its
    # memory: they must be refused by their file type (os.stat) first, checked here, so
    # that a regression fails this test instead of hanging it.
    fifo = base_scenes[0].parent / "fifo"
    if not fifo.exists():
        os.mkfifo(fifo)
    for special in (fifo, Path("/dev/zero")):
        with pytest.raises(DatasetError, match="not a regular file"):
            check_not_special(special, "results file")
    scene = get_dataset("cambridge").load_scene(base_scenes[0], "Toy")
    queries = {frame.name for frame in scene.test_frames}
    lines = format_pose_lines(
        (f.name, f.cam_from_world.quat, f.cam_from_world.t) for f in scene.test_frames
    ).splitlines()

    @timed
    @settings(max_examples=RESULTS_EXAMPLES)
    @given(st.data())
    def case(data):
        folder = Path(tempfile.mkdtemp(prefix="locbench-fuzz-results-"))
        close: list[int] = []
        try:
            mutated, edit = edit_lines(data.draw, lines, 0)
            path, kind, close = results_source(data.draw, folder, "\n".join(mutated) + "\n")
            config = EvaluateConfig(
                dataset="cambridge", root=base_scenes[0], predictions=(path,), names=("fuzz",),
                out=folder / "run", scenes=("Toy",),
            )  # fmt: skip
            try:
                (scored,) = evaluate(config).records
            except LocbenchError as exc:
                message = str(exc)
                assert "\n" not in message and str(path) in message, (kind, edit, message)
                assert not (folder / "run").exists(), (kind, edit)
                outcome = "error"
            else:
                assert kind == "file", (kind, edit, "must be refused, but was scored")
                listed = {line.split()[0] for line in _lines(path) if line.split()}
                localized = round(scored["metrics"]["localized_fraction"] * len(queries))
                assert localized == len(listed & queries), (edit, listed)
                job = store.read_json(folder / "run" / "jobs" / scored["job_id"] / "job.json")
                digest = hashlib.sha256(path.read_bytes()).hexdigest()
                assert job["source"]["sha256"] == digest, edit
                outcome = "scored"
            record_fuzz_case(f"results source {kind}", outcome)
        finally:
            for fd in close:
                os.close(fd)
            shutil.rmtree(folder, ignore_errors=True)

    case()

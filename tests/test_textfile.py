"""The one text-line reader and number parser every input reader uses."""

import os
import re
import resource
import subprocess
import sys
from pathlib import Path

import pytest

from locbench import textfile
from locbench.errors import DatasetError
from locbench.textfile import (
    MAX_ABS,
    closest_name,
    iter_lines,
    parse_int,
    parse_number,
    unknown_name,
)


def test_lines_end_at_newline_or_crlf_only(tmp_path):
    path = tmp_path / "f.txt"
    path.write_bytes(b"\xef\xbb\xbfa\x0bb\r\nc\x0cd\xe2\x80\xa8e\n\nlast")
    assert list(iter_lines(path, "f")) == [
        (1, "a\x0bb"),
        (2, "c\x0cd\u2028e"),
        (3, ""),
        (4, "last"),
    ]


def test_numbers_are_plain_finite_and_bounded():
    assert (
        parse_number("-1.5e3", "f:1") == -1500.0 and parse_number(f"{MAX_ABS:g}", "f:1") == MAX_ABS
    )
    for text, message in [
        ("1_0", "'1_0' is not a number"),
        ("\u0661", "'\u0661' is not a number"),
        ("0x10", "'0x10' is not a number"),
        ("nan", "'nan' is not a finite number"),
        ("-inf", "'-inf' is not a finite number"),
        ("1e400", "'1e400' is not a finite number"),
        ("-2e12", "-2e12 is beyond ±1e+12"),
    ]:
        with pytest.raises(DatasetError, match="^" + re.escape(f"f:3: value {message}")):
            parse_number(text, "f:3")
    assert parse_int("-12", "f:1") == -12
    for text in ("1_0", "1.0", "", "+", "\u0661"):
        with pytest.raises(DatasetError, match="f:2: id .* is not an integer"):
            parse_int(text, "f:2", "id")


def test_an_unknown_name_shows_its_invisible_characters_and_the_closest_name():
    known = [f"seq-{s:02d}/frame-{i:06d}.color.png" for s in (3, 5) for i in range(200)]
    for written in (
        "chess/seq-05/frame-000013.color.png",  # the scene's folder kept
        "seq-05/frame-000013.png",  # .png for .color.png
        "seq-05/frame-000013.color.png\u200b",  # a zero-width space after it
    ):
        message = unknown_name("f.txt:7", written, "is not a frame", known)
        assert message == (
            f"f.txt:7: {written!r} is not a frame; the closest is 'seq-05/frame-000013.color.png'"
        )
    assert "\\u200b" in unknown_name("f:1", "a\u200b", "is not known", ["a"])
    assert closest_name("totally/else.jpg", known) is None
    assert unknown_name("f:1", "x", "is not known", []) == "f:1: 'x' is not known"


def _windows_copy(folder, patterns):
    """Every text file of ``folder`` matching ``patterns`` re-saved as a Windows editor
    saves it: a byte-order mark and CRLF line ends."""
    for pattern in patterns:
        for path in folder.rglob(pattern):
            path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes().replace(b"\n", b"\r\n"))


def _frames(scene):
    return [
        (f.name, f.cam_from_world.quat.tolist(), f.cam_from_world.t.tolist(), f.camera)
        for f in [*scene.train_frames, *scene.test_frames]
    ]


def test_every_text_input_reads_the_same_with_a_byte_order_mark_and_crlf(tmp_path):
    # split files, pose files, intrinsics (nvm), camera lists (cameras.txt), pseudo ground
    # truth: each loader reads the Windows copy as the plain one (results files: see
    # tests/test_results.py)
    from testdata import write_cambridge_scene, write_seven_scenes

    from locbench.datasets import get_dataset
    from locbench.geometry import Pose

    fixture = write_cambridge_scene(tmp_path / "Cambridge")
    folder = fixture.root / fixture.scene
    names = [*fixture.train, *fixture.test]
    (folder / "reconstruction.nvm").write_text(
        f"NVM_V3\n\n{len(names)}\n"
        + "".join(f"{n} {600 + i} 1 0 0 0 0 0 0 -0.01 0\n" for i, n in enumerate(names))
    )
    cambridge = get_dataset("cambridge")
    plain = _frames(cambridge.load_scene(fixture.root, fixture.scene))
    assert len({frame[3] for frame in plain}) == len(names)  # the nvm's focal per image
    _windows_copy(folder, ["*.txt", "*.nvm"])
    assert _frames(cambridge.load_scene(fixture.root, fixture.scene)) == plain
    (folder / "cameras.txt").write_bytes(
        b"\xef\xbb\xbf# Camera list\r\n1 SIMPLE_RADIAL 64 48 50 32 24 0.01\r\n"
    )
    (camera,) = {f.camera for f in cambridge.load_scene(fixture.root, fixture.scene).test_frames}
    assert (camera.width, camera.height) == (64, 48)

    root = tmp_path / "7Scenes"
    seven, truth = write_seven_scenes(root)
    dataset = get_dataset("7scenes")
    plain = _frames(dataset.load_scene(root, "chess"))
    _windows_copy(seven, ["*.txt"])  # TrainSplit.txt, TestSplit.txt, every .pose.txt
    assert _frames(dataset.load_scene(root, "chess")) == plain
    pgt = tmp_path / "pgt" / "sfm" / "7scenes"
    pgt.mkdir(parents=True)
    for split, seqs in (("train", ("seq-01", "seq-02")), ("test", ("seq-03",))):
        rows = []
        for name, world_from_cam in truth.items():
            if name.startswith(seqs):
                pose = Pose.from_world_from_cam_matrix(world_from_cam)
                rows.append(name + " " + " ".join(f"{v:.17g}" for v in [*pose.quat, *pose.t]))
        (pgt / f"chess_{split}.txt").write_text("".join(f"{r} 525\n" for r in rows))
    dataset.use_ground_truth("sfm", tmp_path / "pgt")
    plain = _frames(dataset.load_scene(root, "chess"))
    _windows_copy(pgt, ["*.txt"])
    assert _frames(dataset.load_scene(root, "chess")) == plain


def test_a_suggestion_among_many_names_compares_those_of_the_same_stem(monkeypatch):
    known = [f"seq-{s:02d}/frame-{i:06d}.color.png" for s in (3, 5) for i in range(200)]
    monkeypatch.setattr(textfile, "SUGGEST_SCAN", 100)
    assert closest_name("chess/seq-05/frame-000013.png\u200b", known) == (
        "seq-05/frame-000013.color.png"
    )
    assert closest_name("seq-05/frame-13.color.png", known) is None  # no name of that stem


def test_a_line_longer_than_the_cap_is_an_error_read_no_further(tmp_path):
    """A huge file without a line end (sparse: nothing is written) is refused at its cap,
    not buffered whole."""
    path = tmp_path / "zeros.txt"
    with open(path, "wb") as handle:
        handle.write(b"a 1 2\n")
        handle.truncate(64 * textfile.MAX_LINE_BYTES)
    lines = iter_lines(path, "results file")
    assert next(lines) == (1, "a 1 2")
    with pytest.raises(DatasetError) as caught:
        next(lines)
    assert str(caught.value) == (
        f"{path}:2: results file has a line longer than {textfile.MAX_LINE_BYTES // 2**20} MiB "
        "(no line end in it): not a text file of this kind"
    )
    exact = tmp_path / "long.txt"  # a line of exactly the cap, its line end beyond it, reads
    exact.write_bytes(b"x" * textfile.MAX_LINE_BYTES + b"\nlast")
    assert [(n, len(text)) for n, text in iter_lines(exact, "f")] == [
        (1, textfile.MAX_LINE_BYTES),
        (2, 4),
    ]


def test_a_nul_byte_is_an_error_naming_the_line(tmp_path):
    path = tmp_path / "split.txt"
    path.write_bytes(b"header\nseq1/fr\x00ame.png 1 2\n")
    with pytest.raises(DatasetError) as caught:
        list(iter_lines(path, "split file"))
    assert str(caught.value) == f"{path}:2: split file holds a NUL byte (byte 8 of the line)"


def _read_in_child(path: Path) -> str:
    """What reading ``path`` with iter_lines says, in a child process held to 1 GiB of
    memory and a minute: a reader that blocks or buffers without end fails, not hangs."""
    code = (
        "import sys\n"
        "from locbench.textfile import iter_lines\n"
        "try:\n"
        "    print(sum(1 for _ in iter_lines(sys.argv[1], 'results file')), 'lines')\n"
        "except Exception as exc:\n"
        "    print(type(exc).__name__, exc)\n"
    )

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (2**30, 2**30))

    try:
        done = subprocess.run(
            [sys.executable, "-c", code, str(path)],
            capture_output=True,
            text=True,
            timeout=60,
            preexec_fn=limit,
        )
    except subprocess.TimeoutExpired:
        return "blocked"
    return done.stdout.strip() or done.stderr.strip().splitlines()[-1]


def test_a_pipe_or_a_device_is_refused_without_blocking(tmp_path):
    """A FIFO without a writer would block open() for ever; a pipe would be read once and
    found empty at a second reading; /dev/zero never ends."""
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    for path, kind in [(fifo, "a pipe (FIFO)"), (Path("/dev/zero"), "a character device")]:
        assert _read_in_child(path) == (
            f"DatasetError {path}: results file is {kind}, not a regular file (save it to a "
            "file and give that)"
        )
    read_end, write_end = os.pipe()
    os.write(write_end, b"a 1 2\n")
    os.close(write_end)
    path = Path(f"/dev/fd/{read_end}")
    try:
        with pytest.raises(DatasetError) as caught:
            list(iter_lines(path, "results file"))
    finally:
        os.close(read_end)
    assert str(caught.value) == (
        f"{path}: results file is a pipe (FIFO), not a regular file (save it to a file and "
        "give that)"
    )

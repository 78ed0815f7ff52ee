"""Property-based fuzzing of the cache entries (issue 21): fitted models, a learner's
feature cache, rendered synthetic scenes.

A clean entry is made once; every example copies it, damages it (a byte flipped, the
file cut short or grown, a JSON file replaced by another JSON value or one of its keys
changed, a file deleted or added, the entry replaced by a file or an empty folder; for
the feature cache also a well-formed file of the wrong structure with a manifest that
matches it; for models also valid entries exchanged between their keys' places) and uses
it. The contract:

- model and feature entries, and scenes in the cache: an entry whose bytes are
  unchanged is used without a warning; any other is rebuilt after exactly one warning,
  gives the result of the clean entry, and is left as the clean entry (files that
  match their manifest);
- a scene under a folder the user named is never rendered over: it loads (an unlisted
  file is allowed; without a manifest it is used as it is), or it is a one-line
  DatasetError naming a path in the folder; either way its files stay as they were.
"""

from __future__ import annotations

import copy
import json
import logging
import shutil
from contextlib import contextmanager, suppress
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from testdata import (
    TINY_LEARNER_CONF,
    make_learner_scene,
    record_fuzz_case,
    timed_fuzz,
    write_cambridge_scene,
)

from locbench import store
from locbench.errors import DatasetError
from locbench.jobs import MODEL_MARKER

FUZZ = settings(
    derandomize=True,  # the same cases on every run and machine
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
MODEL_EXAMPLES, FEATURE_EXAMPLES, CACHED_SCENE_EXAMPLES, USER_SCENE_EXAMPLES = 15, 15, 4, 20
EXCHANGE_EXAMPLES = 8

JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-3, 3) | st.floats(-1e3, 1e3) | st.text(max_size=4),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner),
    max_leaves=5,
)


def snapshot(entry: Path, manifest: str = store.CACHE_MANIFEST) -> dict | str:
    """Every file of an entry by relative path (``"file"`` for a file in its place): its
    bytes, but the manifest's parsed content, which is what its own digest covers."""
    if entry.is_file():
        return "file"
    files = {}
    for path in entry.rglob("*"):
        if path.is_file():
            name = path.relative_to(entry).as_posix()
            files[name] = path.read_bytes()
            if name == manifest:
                with suppress(ValueError):
                    files[name] = json.loads(files[name])
    return files


@st.composite
def damage(draw, entry: Path) -> str:
    """Damage the entry folder ``entry`` in place; returns what was done."""
    kind = draw(
        st.sampled_from(
            ["flip", "truncate", "append", "json", "json-key", "delete", "extra", "file", "empty"]
        )
    )
    if kind in ("file", "empty"):
        shutil.rmtree(entry)
        if kind == "file":
            entry.write_bytes(draw(st.binary(max_size=16)))
        else:
            entry.mkdir()
        return kind
    if kind == "extra":
        name = draw(st.sampled_from(["extra.txt", "sub/extra.bin", ".hidden"]))
        (entry / name).parent.mkdir(parents=True, exist_ok=True)
        (entry / name).write_bytes(draw(st.binary(max_size=16)))
        return f"{kind} {name}"
    files = sorted(p for p in entry.rglob("*") if p.is_file())
    if kind.startswith("json"):
        files = [p for p in files if p.suffix == ".json"] or files
    target = draw(st.sampled_from(files))
    data = bytearray(target.read_bytes())
    if kind == "delete":
        target.unlink()
    elif kind == "flip" and data:
        data[draw(st.integers(0, len(data) - 1))] ^= draw(st.integers(1, 255))
        target.write_bytes(bytes(data))
    elif kind == "truncate" and data:
        target.write_bytes(bytes(data[: draw(st.integers(0, len(data) - 1))]))
    elif kind == "json-key":
        try:
            value = json.loads(data)
        except ValueError:
            value = None
        if isinstance(value, dict) and value:
            value[draw(st.sampled_from(sorted(value)))] = draw(JSON_VALUES)
        target.write_text(json.dumps(value))
    elif kind == "json":
        target.write_text(json.dumps(draw(JSON_VALUES)))
    else:  # append, or an empty file that cannot be cut or flipped
        target.write_bytes(bytes(data) + draw(st.binary(min_size=1, max_size=8)))
    return f"{kind} {target.relative_to(entry).as_posix()}"


@contextmanager
def warnings_of(*names: str):
    """The WARNING messages the loggers ``names`` emit inside the block."""
    messages: list[str] = []

    class Collect(logging.Handler):
        def emit(self, record):
            messages.append(record.getMessage())

    handler = Collect(logging.WARNING)
    loggers = [logging.getLogger(n) for n in names]
    for logger in loggers:
        logger.addHandler(handler)
    try:
        yield messages
    finally:
        for logger in loggers:
            logger.removeHandler(handler)


def check_rebuilt(
    entry: Path, clean: dict, changed: bool, warnings: list[str], what: str, manifest: str
) -> None:
    """One warning for a changed entry, none for an unchanged one; the clean entry after."""
    assert len(warnings) == (1 if changed else 0), (what, warnings)
    assert snapshot(entry, manifest) == clean, what


def _scores(record: dict) -> dict:
    return {k: v for k, v in record["metrics"].items() if "time" not in k}


def test_a_damaged_model_entry_is_refitted_with_one_warning(tmp_path):
    from locbench.jobs import JobSpec, execute

    root = tmp_path / "Cambridge"
    write_cambridge_scene(root)

    def spec(run: str) -> JobSpec:
        return JobSpec(
            job_id="mean-pose",
            dataset="cambridge",
            root=str(root),
            scene="Toy",
            localizer="mean-pose",
            spec="mean-pose",
            preset=None,
            conf={},
            seed=0,
            run_dir=str(tmp_path / "runs" / run),
            workdir=str(tmp_path / "cache"),
        )

    first = execute(spec("clean"))
    entry = Path(first["model_dir"])
    clean = snapshot(entry, MODEL_MARKER)
    counter = iter(range(10**6))

    @settings(FUZZ, max_examples=MODEL_EXAMPLES)
    @given(st.data())
    def case(data):
        what = data.draw(damage(entry))
        changed = snapshot(entry, MODEL_MARKER) != clean
        with warnings_of("locbench.jobs") as warnings:
            job = execute(spec(f"r{next(counter)}"))
        assert job["status"] == "done" and _scores(job) == _scores(first), what
        assert job["fit_cached"] is not changed, what
        check_rebuilt(entry, clean, changed, warnings, what, MODEL_MARKER)
        record_fuzz_case("model entry", "refitted" if changed else "reused")

    with timed_fuzz("model entry"):
        case()


def test_valid_model_entries_exchanged_between_keys_are_refitted_with_one_warning_each(tmp_path):
    """Clean entries of two scenes and two seeds, moved to each other's places by a drawn
    permutation: each one out of its place is refitted after one warning (its manifest
    names the key it was written for), each in its place is reused; every job scores as
    the clean one did, and every place holds its own entry again."""
    from locbench.jobs import JobSpec, execute

    root = tmp_path / "Cambridge"
    write_cambridge_scene(root)
    write_cambridge_scene(root, "Other", seed=7)
    cells = [(scene, seed) for scene in ("Toy", "Other") for seed in (0, 1)]

    def spec(scene: str, seed: int, run: str) -> JobSpec:
        return JobSpec(
            job_id=f"cambridge__{scene}__mean-pose__seed{seed}",
            dataset="cambridge",
            root=str(root),
            scene=scene,
            localizer="mean-pose",
            spec="mean-pose",
            preset=None,
            conf={},
            seed=seed,
            run_dir=str(tmp_path / "runs" / run),
            workdir=str(tmp_path / "cache"),
        )

    first = [execute(spec(scene, seed, "clean")) for scene, seed in cells]
    entries = [Path(job["model_dir"]) for job in first]
    clean = [snapshot(entry, MODEL_MARKER) for entry in entries]
    counter = iter(range(10**6))

    @settings(FUZZ, max_examples=EXCHANGE_EXAMPLES)
    @given(st.permutations(range(len(cells))))
    def case(order):
        moved = [tmp_path / f"moving{i}" for i in range(len(entries))]
        for entry, aside in zip(entries, moved, strict=True):
            entry.rename(aside)
        for target, source in zip(entries, order, strict=True):  # place i gets entry order[i]
            moved[source].rename(target)
        run = f"r{next(counter)}"
        with warnings_of("locbench.jobs") as warnings:
            jobs = [execute(spec(scene, seed, run)) for scene, seed in cells]
        misplaced = [i != source for i, source in enumerate(order)]
        assert len(warnings) == sum(misplaced), (order, warnings)
        assert all("written for key" in w for w in warnings), warnings
        for job, clean_job, out_of_place in zip(jobs, first, misplaced, strict=True):
            assert job["status"] == "done" and _scores(job) == _scores(clean_job), order
            assert job["fit_cached"] is not out_of_place, order
        assert [snapshot(entry, MODEL_MARKER) for entry in entries] == clean, order
        record_fuzz_case("exchanged model entries", f"{sum(misplaced)} out of place")

    with timed_fuzz("exchanged model entries"):
        case()


def test_a_damaged_feature_cache_is_rebuilt_with_one_warning(tmp_path, monkeypatch):
    import torch

    from baselines.learning import PoseNetLocalizer
    from baselines.learning import backbone as bb
    from baselines.learning.data import resized_shape
    from locbench.config import merge
    from locbench.localizer import RunContext

    monkeypatch.setattr(bb, "default_weights_path", lambda: tmp_path / "absent.pth")
    scene = make_learner_scene(tmp_path / "scene", lengths=(3, 3), size=32)
    frames = [f for s in scene.train for f in s]
    # the first stage frozen, one random crop cached: a small entry of (N, 2, C, H, W)
    cut = {"backbone": {"freeze_until": "conv1", "cached_crops": 1}}
    conf = merge(PoseNetLocalizer.resolve_conf(copy.deepcopy(TINY_LEARNER_CONF)), cut)
    context = RunContext(seed=0, device="cpu", environment="outdoor", cache_dir=str(tmp_path))
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    loc = PoseNetLocalizer(conf, context)
    loc._shape = resized_shape(frames[0], int(conf["input"]["resize"]))
    torch.manual_seed(0)
    trunk, loc._backbone = bb.load_backbone(None)
    pristine, _ = trunk.split(str(conf["backbone"]["freeze_until"]))
    pristine.requires_grad_(False)
    cache = loc._feature_cache(frames, "cpu")

    def inputs():
        """The training inputs as a fit computes or reads them, and the normalizer."""
        with cache.lock:
            out = loc._trunk_inputs(frames, copy.deepcopy(pristine), "cpu", cache)
        return out.features, loc._normalizer.state()

    clean_features, clean_norm = inputs()
    entry = cache.path
    clean = snapshot(entry)

    @st.composite
    def forged(draw) -> str:
        """A well-formed features.npy or state.pt of the wrong structure, its manifest
        matching."""
        kind = draw(st.sampled_from(["drop", "replace", "slice", "dtype"]))
        key = draw(st.sampled_from(["features", "normalizer", "frozen"]))
        if key == "features":
            features = np.load(entry / "features.npy")
            if kind == "drop":
                (entry / "features.npy").unlink()
            elif kind == "replace":
                np.save(entry / "features.npy", np.array([[1, 2], None], dtype=object))
            elif kind == "slice":
                dim = draw(st.integers(0, features.ndim - 1))
                np.save(entry / "features.npy", features.take(range(features.shape[dim] - 1), dim))
            else:
                np.save(entry / "features.npy", features.astype(np.float64))
        else:
            state = torch.load(entry / "state.pt", weights_only=True)
            if kind in ("drop", "slice", "dtype"):
                del state[key]
            else:
                state[key] = draw(st.sampled_from([[1, 2], 3, None, {"x": torch.zeros(2)}]))
            torch.save(state, entry / "state.pt")
        manifest = store.read_json(entry / store.CACHE_MANIFEST)
        store.write_entry_manifest(entry, manifest)
        return f"forged {kind} {key}"

    @settings(FUZZ, max_examples=FEATURE_EXAMPLES)
    @given(st.data())
    def case(data):
        if data.draw(st.booleans()):
            what = data.draw(forged())
        else:
            what = data.draw(damage(entry))
        changed = snapshot(entry) != clean
        with warnings_of("baselines.learning.localizers") as warnings:
            features, norm = inputs()
        assert np.array_equal(features, clean_features), what
        assert norm["std"] == clean_norm["std"] and norm["mode"] == clean_norm["mode"], what
        check_rebuilt(entry, clean, changed, warnings, what, store.CACHE_MANIFEST)
        record_fuzz_case("feature cache", "rebuilt" if changed else "reused")

    try:
        with timed_fuzz("feature cache"):
            case()
    finally:
        torch.set_num_threads(previous)


TINY_SCENE = dict(
    width=32, height=24, supersample=1, train_sequences=1, train_frames=3, test_sequences=1,
    test_frames=2, frame_spacing_m=1.5,
)  # fmt: skip
SCENE = "indoor-perspective-90"


@pytest.fixture(scope="module")
def clean_scene(tmp_path_factory) -> Path:
    from locbench.datasets.synthetic import SyntheticConfig, generate_scene

    folder = tmp_path_factory.mktemp("scene") / SCENE
    return generate_scene(folder, "indoor", "perspective-90", SyntheticConfig(**TINY_SCENE))


def _images(files: dict | str) -> dict:
    """A scene's frames, masks and split files: what a render reproduces byte for byte
    (its description also notes the render's seconds)."""
    assert isinstance(files, dict)
    return {k: v for k, v in files.items() if not k.startswith("locbench_")}


def test_a_damaged_scene_in_the_cache_is_rendered_again_with_one_warning(
    clean_scene, tmp_path, monkeypatch
):
    from locbench.datasets.synthetic import SyntheticConfig, SyntheticDataset

    monkeypatch.setenv("LOCBENCH_CACHE", str(tmp_path / "cache"))
    dataset = SyntheticDataset(SyntheticConfig(**TINY_SCENE))
    folder = dataset.default_root() / SCENE
    clean = snapshot(clean_scene)

    @settings(FUZZ, max_examples=CACHED_SCENE_EXAMPLES)
    @given(st.data())
    def case(data):
        store.remove_entry(folder)
        shutil.copytree(clean_scene, folder)
        what = data.draw(damage(folder))
        changed = snapshot(folder) != clean
        with warnings_of("locbench.datasets.synthetic.generator") as warnings:
            scene = dataset.load_scene(None, SCENE)
        assert len(warnings) == (1 if changed else 0), (what, warnings)
        assert [len(s) for s in scene.train] == [TINY_SCENE["train_frames"]], what
        assert _images(snapshot(folder)) == _images(clean), what
        store.verify_entry(folder)
        record_fuzz_case("cached scene", "rendered again" if changed else "reused")

    with timed_fuzz("cached scene"):
        case()


def test_a_damaged_scene_under_a_user_folder_is_never_rendered_over(clean_scene, tmp_path):
    from locbench.datasets.synthetic import SyntheticConfig, SyntheticDataset

    dataset = SyntheticDataset(SyntheticConfig(**TINY_SCENE))  # renders an empty folder
    root = tmp_path / "user"
    folder = root / SCENE
    clean = snapshot(clean_scene)

    @settings(FUZZ, max_examples=USER_SCENE_EXAMPLES)
    @given(st.data())
    def case(data):
        store.remove_entry(folder)
        shutil.copytree(clean_scene, folder)
        what = data.draw(damage(folder))
        before = snapshot(folder)
        try:
            scene = dataset.load_scene(root, SCENE)
        except DatasetError as exc:
            message = str(exc)
            assert "\n" not in message and str(root) in message, (what, message)
            assert snapshot(folder) == before, what
            record_fuzz_case("user scene", "error")
            return
        if before == {}:  # an empty folder is a scene to render
            assert _images(snapshot(folder)) != {}, what
            record_fuzz_case("user scene", "rendered into an empty folder")
            return
        assert snapshot(folder) == before, what
        listed = {k for k in clean if not k.startswith("locbench_")}
        assert _images(before).keys() >= listed, what
        assert len(scene.test[0]) == TINY_SCENE["test_frames"], what
        record_fuzz_case("user scene", "loaded")

    with timed_fuzz("user scene"):
        case()

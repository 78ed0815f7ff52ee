import math
import os
from pathlib import Path

import numpy as np
import pytest

from locbench import store
from locbench.errors import LocbenchError


def test_json_keeps_non_finite_values(tmp_path):
    path = tmp_path / "a" / "m.json"
    store.write_json(path, {"t": math.inf, "r": np.float64(2.5), "n": [math.nan, 1]})
    back = store.read_json(path)
    assert back["t"] == math.inf and back["r"] == 2.5 and math.isnan(back["n"][0])
    assert not [p for p in path.parent.iterdir() if p.name.endswith(".tmp")]


def test_an_interrupted_write_leaves_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "x.txt"
    store.write_text(path, "old")

    def broken_replace(*args):
        raise KeyboardInterrupt

    monkeypatch.setattr(store.os, "replace", broken_replace)
    with pytest.raises(KeyboardInterrupt):
        store.write_text(path, "new")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["x.txt"]


def test_model_files_round_trip_and_broken_ones_are_named(tmp_path):
    store.write_model(tmp_path, "m", {"a": np.arange(3)}, {"format": 1})
    meta, arrays = store.read_model(tmp_path, "m", "test model")
    assert meta == {"format": 1} and arrays["a"].tolist() == [0, 1, 2]
    (tmp_path / "m.npz").write_bytes(b"junk")
    with pytest.raises(LocbenchError, match="cannot load the test model"):
        store.read_model(tmp_path, "m", "test model")
    with pytest.raises(LocbenchError, match="cannot load the test model"):
        store.read_model(tmp_path / "missing", "m", "test model")


def test_metrics_table_columns_do_not_depend_on_key_order():
    base = {"dataset": "d", "scene": "s", "localizer": "l", "seed": 0, "status": "done"}
    a = {**base, "metrics": {"queries": 3, "zeta": 1.0, "alpha": 2.0}}
    b = {**base, "metrics": {"alpha": 2.0, "queries": 3, "zeta": 1.0}}
    assert list(store.metrics_table([a]).columns) == list(store.metrics_table([b]).columns)


def ordinary_modes(tmp_path):
    """The modes open() and mkdir() give under the current umask (probed, not assumed)."""
    probe = tmp_path / "probe"
    probe.write_text("")
    probe_dir = tmp_path / "probe_dir"
    probe_dir.mkdir()
    return probe.stat().st_mode & 0o777, probe_dir.stat().st_mode & 0o777


@pytest.mark.parametrize("umask", [0o022, 0o002, 0o077])
def test_atomic_writes_and_temporary_folders_get_the_ordinary_modes(tmp_path, umask):
    old = os.umask(umask)
    try:
        file_mode, dir_mode = ordinary_modes(tmp_path)
        assert file_mode == 0o666 & ~umask and dir_mode == 0o777 & ~umask
        store.write_text(tmp_path / "a.txt", "x")
        store.write_json(tmp_path / "sub" / "b.json", {})
        store.write_model(tmp_path / "model", "m", {"a": np.arange(2)}, {})
        for path in (tmp_path / "a.txt", tmp_path / "sub/b.json", tmp_path / "model/m.npz"):
            assert path.stat().st_mode & 0o777 == file_mode, path
        folder = store.make_temp_dir(tmp_path / "parent", "model")
        assert folder.parent == tmp_path / "parent" and folder.name.startswith(".model.")
        assert folder.stat().st_mode & 0o777 == dir_mode
    finally:
        os.umask(old)


def test_read_model_refuses_non_finite_arrays_and_wrong_shapes(tmp_path):
    arrays = {"a": np.array([1.0, np.nan]), "i": np.arange(6).reshape(2, 3)}
    store.write_model(tmp_path, "m", arrays, {})
    with pytest.raises(LocbenchError, match=rf"{tmp_path}: m.npz: array 'a' of the x holds NaN"):
        store.read_model(tmp_path, "m", "x")
    _, back = store.read_model(tmp_path, "m", "x", require_finite=False, shapes={"i": (2, None)})
    assert np.isnan(back["a"][1])
    with pytest.raises(
        LocbenchError, match=r"array 'i' of the x has shape \(2, 3\), expected \(3, \*\)"
    ):
        store.read_model(tmp_path, "m", "x", require_finite=False, shapes={"i": (3, None)})
    with pytest.raises(LocbenchError, match="has no array 'z'"):
        store.read_model(tmp_path, "m", "x", require_finite=False, shapes={"z": (1,)})


def test_a_transaction_commits_everything_or_nothing(tmp_path):
    root = tmp_path / "run"
    store.write_text(root / "run.json", "old\n")
    with pytest.raises(RuntimeError), store.Transaction(root) as tx:
        tx.write_text(root / "jobs" / "a" / "job.json", "{}\n")
        tx.write_text(root / "run.json", "new\n")
        assert tx.source(root / "run.json").read_text() == "new\n"  # reads see the stage
        assert tx.listdir(root / "jobs") == ["a"]
        raise RuntimeError("a late failure")
    assert sorted(p.name for p in root.iterdir()) == ["run.json"]
    assert (root / "run.json").read_text() == "old\n"
    with store.Transaction(root) as tx:
        tx.write_text(root / "jobs" / "a" / "job.json", "{}\n")
        tx.write_text(root / "run.json", "new\n")
        tx.delete(root / "gone.txt")
    assert (root / "jobs" / "a" / "job.json").read_text() == "{}\n"
    assert (root / "run.json").read_text() == "new\n"
    assert not list(root.glob(f".{store.STAGE_PREFIX}.*"))


def test_a_transaction_into_a_new_folder_that_fails_leaves_no_folder(tmp_path):
    refused = pytest.raises(LocbenchError, match="outside the run folder")
    with refused, store.Transaction(tmp_path / "a" / "run") as tx:
        tx.write_text(tmp_path / "a" / "run" / "table.md", "x")
        tx.write_text(tmp_path / "a" / "run" / ".." / "escape.md", "x")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_transaction_never_writes_through_a_link_out(tmp_path):
    root, elsewhere = tmp_path / "run", tmp_path / "elsewhere"
    root.mkdir()
    elsewhere.mkdir()
    (root / "plots").symlink_to(elsewhere)
    refused = pytest.raises(LocbenchError, match="outside the run folder")
    with refused, store.Transaction(root) as tx:
        tx.write_bytes(root / "plots" / "errors_x.png", b"png")
    assert not list(elsewhere.iterdir())


def test_a_killed_commands_staging_folder_is_removed_by_the_next(tmp_path):
    root = tmp_path / "run"
    stale = root / f".{store.STAGE_PREFIX}.dead"
    (stale / "jobs").mkdir(parents=True)
    with store.Transaction(root) as tx:
        tx.write_text(root / "table.md", "x")
    assert not stale.exists() and (root / "table.md").read_text() == "x"


def _entry(tmp_path):
    entry = tmp_path / "entry"
    store.write_bytes(entry / "model.npz", b"\x00" * 10)
    store.write_text(entry / "sub" / "meta.json", "{}")
    store.write_entry_manifest(entry, {"kind": "test"})
    return entry


def test_a_cache_entry_is_trusted_only_as_its_manifest_lists_it(tmp_path):
    entry = _entry(tmp_path)
    record = store.verify_entry(entry)
    assert record["kind"] == "test" and sorted(record["files"]) == ["model.npz", "sub/meta.json"]
    damages = {
        "sha256 differs": lambda: (entry / "model.npz").write_bytes(b"\x01" * 10),
        "size differs": lambda: (entry / "model.npz").write_bytes(b"\x00" * 9),
        "missing": lambda: (entry / "sub" / "meta.json").unlink(),
        "not listed": lambda: (entry / "extra.txt").write_text("x"),
        "does not parse": lambda: (entry / store.CACHE_MANIFEST).write_text("{"),
        "not a manifest": lambda: (entry / store.CACHE_MANIFEST).write_text("[1]"),
    }
    for needle, damage in damages.items():
        store.remove_entry(entry)
        entry = _entry(tmp_path)
        damage()
        with pytest.raises(store.DamagedEntry, match=needle) as info:
            store.verify_entry(entry)
        assert "\n" not in str(info.value)
    (entry / "extra.txt").unlink(missing_ok=True)
    store.remove_entry(entry)
    entry.write_text("a file where a folder belongs")
    with pytest.raises(store.DamagedEntry, match="is not a folder"):
        store.verify_entry(entry)
    fresh = store.make_temp_dir(tmp_path, "entry")
    store.write_entry_manifest(fresh, {})
    store.move_into_place(fresh, entry)  # replaces the file
    assert store.verify_entry(entry)["files"] == {}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["entry"]  # nothing left aside


def test_a_job_written_from_its_record_or_its_json_is_the_same_bytes(tmp_path):
    import pandas as pd

    from locbench.jobs import job_id
    from locbench.records import JobRecord

    jid = job_id("d", "s", "l", 0)  # a record is read back only from the folder it names
    record = JobRecord.new(job_id=jid, dataset="d", scene="s", localizer="l", seed=0, spec="l",
                           preset=None, conf={"x": 1.5}, status="failed", message="boom",
                           device="cpu", key="k")  # fmt: skip
    empty = pd.DataFrame(columns=store.PREDICTION_COLUMNS)
    a, b = tmp_path / "a" / jid, tmp_path / "b" / jid
    written = store.write_job(a, empty, {}, record)
    assert store.write_job(b, empty, {}, record.to_json()) == written
    assert (a / store.JOB_FILE).read_text() == (b / store.JOB_FILE).read_text()
    assert store.read_job(a) == written
    assert written["queries"] == 0 and written["message"] == "boom"


def test_a_relative_root_takes_paths_relative_to_the_working_folder(tmp_path, monkeypatch):
    """``locbench compare`` without --out writes into runs/DATASET, a relative root, and
    passes ``run_dir / name``: the file lands in the root, not in root/runs/DATASET; a
    study's variant ``runs/runs/v`` under ``--out runs`` stays where it was named."""
    monkeypatch.chdir(tmp_path)
    root = Path("runs") / "cambridge"
    with store.Transaction(root) as tx:
        tx.write_text(root / "metrics.csv", "a\n")
    assert (tmp_path / "runs/cambridge/metrics.csv").read_text() == "a\n"
    assert not (tmp_path / "runs/cambridge/runs").exists()
    with store.Transaction(Path("runs")) as tx:
        tx.write_text(Path("runs") / "runs" / "v" / "table.md", "b\n")
    assert (tmp_path / "runs/runs/v/table.md").read_text() == "b\n"
    with pytest.raises(LocbenchError), store.Transaction(root) as tx:
        tx.write_text("README.md", "c\n")  # the working folder's, outside the root


def test_the_cache_variable_expands_tilde_everywhere_it_is_read(tmp_path, monkeypatch):
    from locbench.datasets.synthetic import SyntheticDataset
    from locbench.runner import RunConfig

    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("LOCBENCH_CACHE", "~/x")
    assert store.default_cache_dir() == tmp_path / "x"
    assert SyntheticDataset().default_root() == tmp_path / "x" / "synthetic"
    run = RunConfig(dataset="cambridge", root=tmp_path, out=tmp_path / "run")
    assert run.workdir == tmp_path / "x"
    monkeypatch.setenv("LOCBENCH_CACHE", "")  # set but empty: the default
    assert store.default_cache_dir() == tmp_path / ".cache" / "locbench"

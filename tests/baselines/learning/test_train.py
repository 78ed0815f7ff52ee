import numpy as np
import pytest
import torch

from baselines.learning import LstmRegLocalizer, PoseNetLocalizer
from baselines.learning import backbone as bb
from baselines.learning import train as train_module
from baselines.learning.train import NonFiniteLoss, split_validation
from locbench.config import merge
from locbench.localizer import RunContext


@pytest.fixture(autouse=True)
def _no_hub_weights(tmp_path, monkeypatch):
    monkeypatch.setattr(bb, "default_weights_path", lambda: tmp_path / "absent.pth")


def _loc(cls, base, epochs, extra=None):
    conf = merge(cls.resolve_conf(base), {"train": {"epochs": epochs}, **(extra or {})})
    return cls(conf, RunContext(seed=3))


def test_resume_reaches_the_same_state(tiny_scene, tmp_path, tiny_conf):
    extra = {"head": {"dropout": 0.5}, "train": {"epochs": 6, "val_fraction": 0.5}}
    straight = _loc(LstmRegLocalizer, tiny_conf, 6, extra)
    straight.fit(tiny_scene.train, tmp_path / "straight")
    first = _loc(LstmRegLocalizer, tiny_conf, 3, merge(extra, {"train": {"epochs": 3}}))
    first.fit(tiny_scene.train, tmp_path / "resumed")
    resumed = _loc(LstmRegLocalizer, tiny_conf, 6, extra)
    resumed.fit(tiny_scene.train, tmp_path / "resumed")
    assert resumed._result.resumed_from == 3
    a, b = straight._network.state_dict(), resumed._network.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert straight._result.history == resumed._result.history
    # a finished run is not trained again
    again = _loc(LstmRegLocalizer, tiny_conf, 6, extra)
    again.fit(tiny_scene.train, tmp_path / "resumed")
    assert again._result.resumed_from == 6 and len(again._result.history) == 6


def test_more_epochs_continue_the_fit_through_the_job_cache(tmp_path, tiny_conf):
    """A job fitted for E epochs, rerun with 2E, trains only epochs E+1..2E: the scratch
    folder is keyed by resume_conf (no epochs), the model cache by fit_conf (epochs)."""
    from testdata import write_cambridge_scene

    from locbench.jobs import JobSpec, execute

    data = write_cambridge_scene(tmp_path / "data")

    def job(epochs: int, job_id: str) -> dict:
        conf = PoseNetLocalizer.resolve_conf(merge(tiny_conf, {"train": {"epochs": epochs}}))
        spec = JobSpec(
            job_id=job_id,
            dataset="cambridge",
            root=str(data.root),
            scene=data.scene,
            localizer="posenet",
            spec="posenet",
            preset=None,
            conf=conf,
            seed=0,
            run_dir=str(tmp_path / "run"),
            workdir=str(tmp_path / "cache"),
        )
        record = execute(spec)
        assert record["status"] == "done", record.get("message")
        return record

    short = job(3, "short")
    assert short["runtime_info"]["epochs_run"] == 3
    assert "resumed_from_epoch" not in short["runtime_info"]
    longer = job(6, "longer")
    assert not longer["fit_cached"] and longer["model_dir"] != short["model_dir"]
    assert longer["runtime_info"]["resumed_from_epoch"] == 3
    assert longer["runtime_info"]["epochs_run"] == 6
    # each length keeps its own cached model
    assert job(3, "short-again")["fit_cached"] and job(6, "longer-again")["fit_cached"]


def test_a_cosine_schedule_is_not_continued(tiny_scene, tmp_path, tiny_conf):
    """Its rate depends on the epoch count: 2E epochs start over rather than continue."""
    cosine = {"lr_schedule": "cosine"}
    first = _loc(PoseNetLocalizer, tiny_conf, 2, {"train": {**cosine, "epochs": 2}})
    first.fit(tiny_scene.train, tmp_path)
    again = _loc(PoseNetLocalizer, tiny_conf, 4, {"train": {**cosine, "epochs": 4}})
    again.fit(tiny_scene.train, tmp_path)
    assert again._result.resumed_from is None and again._result.epochs_run == 4


def test_non_finite_loss_stops_with_the_epoch_and_keeps_the_last_checkpoint(
    tiny_scene, tmp_path, monkeypatch, tiny_conf
):
    real = train_module.pose_loss
    calls = {"n": 0}
    batches_per_epoch = 3  # 12 frames, batch size 4, T = 1
    monkeypatch.setattr(train_module, "CHECKPOINT_SECONDS", 0.0)  # a checkpoint every epoch

    def failing(*args, **kwargs):
        calls["n"] += 1
        parts = real(*args, **kwargs)
        if calls["n"] > 2 * batches_per_epoch:  # diverges in epoch 3
            parts.total = parts.total * float("nan")
        return parts

    monkeypatch.setattr(train_module, "pose_loss", failing)
    loc = _loc(PoseNetLocalizer, tiny_conf, 10, {"train": {"epochs": 10, "lr": 0.5}})
    with pytest.raises(NonFiniteLoss) as err:
        loc.fit(tiny_scene.train, tmp_path)
    message = str(err.value)
    assert "epoch 3" in message and "learning rate" in message and "β" in message
    assert "train.lr = 0.5" in message
    state = torch.load(tmp_path / "checkpoints" / "last.pt", weights_only=True)
    assert state["epoch"] == 2 and "(epoch 2)" in message
    assert all(torch.isfinite(v).all() for v in state["network"].values() if v.is_floating_point())


def test_checkpoints_are_written_at_most_every_checkpoint_seconds(tiny_scene, tmp_path, tiny_conf):
    """A short fit writes last.pt at its start and its end only, and the end's is whole."""
    writes = []
    real = train_module.save_file

    def counting(path, payload):
        writes.append((path.name, payload.get("epoch")))
        real(path, payload)

    loc = _loc(PoseNetLocalizer, tiny_conf, 10, {"train": {"epochs": 4, "select": "last"}})
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(train_module, "save_file", counting)
        loc.fit(tiny_scene.train, tmp_path)
    assert [w for w in writes if w[0] == "last.pt"] == [("last.pt", 0), ("last.pt", 4)]
    assert not any(name == "best.pt" for name, _ in writes)  # select = last never reads it


def test_validation_comes_from_held_back_training_sequences():
    rng = np.random.default_rng(0)
    seqs = [np.arange(i * 10, i * 10 + 10) for i in range(5)]
    fit, val = split_validation(seqs, 0.2, rng)
    assert len(val) == 1 and len(fit) == 4
    fit_frames = set(np.concatenate(fit).tolist())
    assert not fit_frames & set(np.concatenate(val).tolist())
    fit, val = split_validation([np.arange(20)], 0.25, rng)
    assert fit[0].tolist() == list(range(15)) and val[0].tolist() == list(range(15, 20))
    assert split_validation(seqs, 0.0, rng) == (seqs, [])
    fit, val = split_validation(seqs[:2], 0.9, rng)
    assert len(fit) == 1 and len(val) == 1


def test_cosine_schedule_decays_from_lr_towards_zero():
    from baselines.learning.train import epoch_lr

    lrs = [epoch_lr(1e-3, "cosine", e, 10) for e in range(1, 11)]
    assert lrs[0] == pytest.approx(1e-3) and all(
        a > b > 0 for a, b in zip(lrs[:-1], lrs[1:], strict=True)
    )
    assert lrs[-1] < 0.05 * 1e-3
    assert epoch_lr(1e-3, "constant", 7, 10) == 1e-3


@pytest.mark.parametrize("select", ["best", "last"])
def test_select_keeps_the_best_validation_epoch_or_the_last(
    tiny_scene, tmp_path, tiny_conf, select
):
    # patience 3 < epochs - 1: early stopping could fire, so validation runs for `last` too
    extra = {"train": {"epochs": 5, "val_fraction": 0.5, "patience": 3, "select": select}}
    loc = _loc(PoseNetLocalizer, tiny_conf, 5, extra)
    loc.fit(tiny_scene.train, tmp_path)
    result = loc._result
    scores = [h["val_score"] for h in result.history]
    assert result.best_epoch == int(np.argmin(scores)) + 1
    assert result.selected_epoch == (result.best_epoch if select == "best" else 5)
    last = torch.load(tmp_path / "checkpoints" / "last.pt", weights_only=True)["network"]
    state = loc._network.state_dict()
    same_as_last = all(torch.equal(state[k], last[k].to(state[k].dtype)) for k in state)
    assert same_as_last == (select == "last" or result.best_epoch == 5)
    assert loc.runtime_info()["selected_epoch"] == result.selected_epoch
    with pytest.raises(Exception, match="train.select"):
        _loc(PoseNetLocalizer, tiny_conf, 5, {"train": {"select": "median"}}).fit(
            tiny_scene.train, tmp_path / "bad"
        )


@pytest.mark.parametrize(
    ("select", "patience", "held_back"),
    [("last", 5, False), ("last", 4, False), ("last", 3, True), ("best", 50, True)],
)
def test_a_walk_is_held_back_only_when_validation_decides_something(
    scene_factory, tmp_path, tiny_conf, monkeypatch, select, patience, held_back
):
    # four training walks, as the synthetic scenes; 5 epochs: stopping needs patience < 4
    scene = scene_factory(tmp_path / "scene", lengths=(4, 4, 4, 4), size=32)
    seen = []

    def record(setup, checkpoint_dir, log=None):
        seen.append(setup)
        return train_module.TrainResult()

    monkeypatch.setattr("baselines.learning.localizers.run_training", record)
    extra = {"train": {"epochs": 5, "val_fraction": 0.25, "patience": patience, "select": select}}
    _loc(PoseNetLocalizer, tiny_conf, 5, extra).fit(scene.train, tmp_path / "fit")
    (setup,) = seen
    fitted = sorted(np.concatenate(setup.train_sequences).tolist())
    if held_back:
        assert len(setup.train_sequences) == 3 and len(setup.val_sequences) == 1
        assert len(fitted) == 12
    else:  # nothing is selected or stopped on validation: every walk is fitted
        assert len(setup.train_sequences) == 4 and setup.val_sequences == []
        assert fitted == list(range(16))
    assert train_module.validation_used(select, patience, 5) == held_back


def test_windows_per_epoch_holds_the_adam_steps_per_epoch_across_t(
    scene_factory, tmp_path, tiny_conf, monkeypatch
):
    from baselines.learning import LstmLocalizer

    scene = scene_factory(tmp_path / "scene", lengths=(12, 9), size=32)
    steps_taken = []
    original = torch.optim.Adam.step

    def counted(self, *args, **kwargs):
        steps_taken[-1] += 1
        return original(self, *args, **kwargs)

    monkeypatch.setattr(torch.optim.Adam, "step", counted)
    per_t = {}
    for per_epoch in (0, 10):
        for window in (2, 5):
            steps_taken.append(0)
            extra = {"window": window, "train": {"epochs": 2, "windows_per_epoch": per_epoch}}
            _loc(LstmLocalizer, tiny_conf, 2, extra).fit(
                scene.train, tmp_path / f"{per_epoch}{window}"
            )
            per_t[per_epoch, window] = steps_taken[-1]
    # batch_size 4: 10 windows are 3 batches per epoch whatever T
    assert per_t[10, 2] == per_t[10, 5] == 2 * 3
    # the partition into non-overlapping windows gives T = 2 more steps than T = 5
    assert per_t[0, 2] > per_t[0, 5]
    with pytest.raises(Exception, match="train.windows_per_epoch"):
        _loc(LstmLocalizer, tiny_conf, 2, {"train": {"windows_per_epoch": -1}})


def test_block_test_windows_reset_the_state_at_each_block_start():
    from baselines.learning.models import LstmHead, PoseRegressor
    from baselines.learning.train import predict_features_with_gates

    torch.manual_seed(0)
    head = LstmHead(16, 8, 0.0, PoseRegressor(8, 0.5)).eval()
    features = torch.randn(11, 16)  # blocks of 4: 0-3, 4-7, 8-10
    blocks, gates = predict_features_with_gates(head, features, 4, "blocks")
    sliding, _ = predict_features_with_gates(head, features, 4, "sliding")
    with torch.no_grad():
        expected = torch.cat([head(features[None, a:b])[0] for a, b in ((0, 4), (4, 8), (8, 11))])
    assert torch.allclose(blocks, expected, atol=1e-5) and gates.shape == (11, 8)
    # the first block is the sliding windows' start; later, the two differ but at block ends
    assert torch.allclose(blocks[:4], sliding[:4], atol=1e-5)
    assert torch.allclose(blocks[7], sliding[7], atol=1e-5)
    assert not torch.allclose(blocks[4:7], sliding[4:7], atol=1e-3)
    short, _ = predict_features_with_gates(head, features[:3], 4, "blocks")  # one short block
    assert torch.allclose(short, expected[:3], atol=1e-5)


@pytest.mark.parametrize("edit", ["network", "truncate", "best"])
def test_an_edited_checkpoint_is_never_resumed_the_fit_starts_over(
    tiny_scene, tmp_path, tiny_conf, caplog, edit
):
    """A checkpoint is resumed only when its files match the manifest written with them
    (as a cache entry is trusted), else the fit starts over and says so in one line."""
    import logging

    extra = {"train": {"epochs": 3, "val_fraction": 0.5, "select": "best"}}
    clean = _loc(PoseNetLocalizer, tiny_conf, 3, extra)
    clean.fit(tiny_scene.train, tmp_path / "clean")
    _loc(PoseNetLocalizer, tiny_conf, 3, extra).fit(tiny_scene.train, tmp_path / "edited")
    folder = tmp_path / "edited" / "checkpoints"
    if edit == "truncate":
        data = (folder / "last.pt").read_bytes()
        (folder / "last.pt").write_bytes(data[: len(data) // 2])
    else:  # a well-formed checkpoint of this configuration, other weights
        path = folder / ("best.pt" if edit == "best" else "last.pt")
        state = torch.load(path, weights_only=True)
        state["network"] = {k: v + 1 if v.is_floating_point() else v
                            for k, v in state["network"].items()}  # fmt: skip
        torch.save(state, path)
    caplog.clear()
    with caplog.at_level(logging.INFO):
        again = _loc(PoseNetLocalizer, tiny_conf, 3, extra)
        again.fit(tiny_scene.train, tmp_path / "edited")
    assert again._result.resumed_from is None and again._result.epochs_run == 3
    a, b = clean._network.state_dict(), again._network.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)  # as the clean fit, not the edited one
    lines = [r.getMessage() for r in caplog.records if "not resuming" in r.getMessage()]
    assert len(lines) == 1 and str(folder) in lines[0] and "\n" not in lines[0], lines
    # the new checkpoints are sealed again: a third fit resumes from them
    third = _loc(PoseNetLocalizer, tiny_conf, 3, extra)
    third.fit(tiny_scene.train, tmp_path / "edited")
    assert third._result.resumed_from == 3

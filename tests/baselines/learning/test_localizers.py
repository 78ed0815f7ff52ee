import numpy as np
import pytest
import torch

from baselines.learning import (
    BayesianPoseNetLocalizer,
    LstmLocalizer,
    LstmRegLocalizer,
    PoseNetLocalizer,
)
from baselines.learning import backbone as bb
from baselines.learning.localizers import centre_scale
from locbench.config import merge
from locbench.errors import ConfigError, LocbenchError
from locbench.geometry import mean_pose, rotation_error_deg, translation_error_m
from locbench.localizer import RunContext, check_predictions, load_localizer_class

ALL = [PoseNetLocalizer, BayesianPoseNetLocalizer, LstmLocalizer, LstmRegLocalizer]
OVERFIT = {"train": {"epochs": 150, "lr": 1e-3}}


@pytest.fixture(autouse=True)
def _no_hub_weights(tmp_path, monkeypatch):
    monkeypatch.setattr(bb, "default_weights_path", lambda: tmp_path / "absent.pth")


def _fit(cls, scene, workdir, base, extra=None, seed=0):
    conf = merge(cls.resolve_conf(base), extra or {})
    loc = cls(conf, RunContext(seed=seed, device="cpu", environment=scene.environment))
    loc.fit(scene.train, workdir)
    return loc


def _errors(predictions, sequence):
    t = [
        translation_error_m(p.cam_from_world, f.cam_from_world)
        for p, f in zip(predictions, sequence, strict=True)
    ]
    r = [
        rotation_error_deg(p.cam_from_world, f.cam_from_world)
        for p, f in zip(predictions, sequence, strict=True)
    ]
    return np.array(t), np.array(r)


@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.__name__)
def test_each_model_overfits_a_handful_of_frames(cls, tiny_scene, tmp_path, tiny_conf):
    loc = _fit(cls, tiny_scene, tmp_path, tiny_conf, OVERFIT)
    frames = tiny_scene.train_frames
    mean = mean_pose([f.cam_from_world for f in frames])
    mean_t = np.median([translation_error_m(mean, f.cam_from_world) for f in frames])
    mean_r = np.median([rotation_error_deg(mean, f.cam_from_world) for f in frames])
    errors_t, errors_r = [], []
    for sequence in tiny_scene.train:
        predictions = loc.localize(sequence)
        check_predictions(predictions, sequence, cls.__name__)
        assert all(p.localized and p.info["time_s"] > 0 for p in predictions)
        t, r = _errors(predictions, sequence)
        errors_t.append(t)
        errors_r.append(r)
    assert np.median(np.concatenate(errors_t)) < 0.4 * mean_t
    assert np.median(np.concatenate(errors_r)) < 0.6 * mean_r
    info = loc.runtime_info()
    assert info["backbone_weights"].startswith("random initialization")
    assert info["epochs_run"] == 150 and info["parameters"] > 5_000_000
    assert info["fit_frozen_pass_s"] > 0 and info["fit_training_s"] > 0  # bench scale's split


def test_info_carries_gates_and_uncertainty(tiny_scene, tmp_path, tiny_conf):
    extra = {"train": {"epochs": 3}, "head": {"dropout": 0.5}}
    lstm = _fit(LstmLocalizer, tiny_scene, tmp_path / "lstm", tiny_conf, extra)
    for p in lstm.localize(tiny_scene.test[0]):
        assert 0.0 <= p.info["input_gate_median"] <= 1.0
    bayes = _fit(
        BayesianPoseNetLocalizer,
        tiny_scene,
        tmp_path / "bayes",
        tiny_conf,
        {**extra, "mc_samples": 8},
    )
    predictions = bayes.localize(tiny_scene.test[0])
    assert all(p.info["uncertainty_m"] > 0 and p.info["uncertainty_deg"] > 0 for p in predictions)
    # Monte Carlo sampling is seeded: the same call gives the same answer
    again = bayes.localize(tiny_scene.test[0])
    assert [p.info["uncertainty_m"] for p in predictions] == [
        p.info["uncertainty_m"] for p in again
    ]


def test_sequence_shorter_than_the_window_is_handled(scene_factory, tmp_path, tiny_conf):
    scene = scene_factory(tmp_path / "scene", lengths=(2, 5, 1))
    loc = _fit(LstmRegLocalizer, scene, tmp_path / "work", tiny_conf, {"train": {"epochs": 2}})
    for sequence in scene.test:
        predictions = loc.localize(sequence)
        assert len(predictions) == len(sequence) and all(p.localized for p in predictions)


@pytest.mark.parametrize("cut", ["none", "inception5a"])
def test_trainable_backbone_paths(scene_factory, tmp_path, cut, tiny_conf):
    scene = scene_factory(tmp_path / "scene", lengths=(4, 4))
    extra = {"backbone": {"freeze_until": cut, "cached_crops": 2}, "input": {"resize": 40}}
    extra["train"] = {"epochs": 2, "val_fraction": 0.5}
    loc = _fit(LstmLocalizer, scene, tmp_path / "work", tiny_conf, extra)
    assert len(loc._result.history) == 2 and "val_median_m" in loc._result.history[0]
    assert all(p.localized for p in loc.localize(scene.test[0]))


def test_cpu_training_is_deterministic_for_a_seed(tiny_scene, tmp_path, tiny_conf):
    extra = {"train": {"epochs": 4}, "head": {"dropout": 0.5}}
    a = _fit(LstmRegLocalizer, tiny_scene, tmp_path / "a", tiny_conf, extra)
    b = _fit(LstmRegLocalizer, tiny_scene, tmp_path / "b", tiny_conf, extra)
    c = _fit(LstmRegLocalizer, tiny_scene, tmp_path / "c", tiny_conf, extra, seed=1)
    sa, sb, sc = (x._network.state_dict() for x in (a, b, c))
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


def test_save_and_load_give_the_same_predictions(tiny_scene, tmp_path, tiny_conf):
    loc = _fit(
        BayesianPoseNetLocalizer, tiny_scene, tmp_path / "work", tiny_conf, {"train": {"epochs": 2}}
    )
    loc.save(tmp_path / "model")
    other = BayesianPoseNetLocalizer(loc.conf, loc.context)
    other.load(tmp_path / "model")
    for p, q in zip(
        loc.localize(tiny_scene.test[0]), other.localize(tiny_scene.test[0]), strict=True
    ):
        assert np.allclose(p.cam_from_world.matrix(), q.cam_from_world.matrix(), atol=1e-6)
        assert p.info["uncertainty_m"] == pytest.approx(q.info["uncertainty_m"], abs=1e-6)
    assert other.runtime_info()["backbone_weights"] == loc.runtime_info()["backbone_weights"]
    assert "fit_training_s" not in other.runtime_info()  # a loaded model was not fitted here
    # mc_samples is a query option: the same network serves any number of samples ...
    fewer = BayesianPoseNetLocalizer(merge(loc.conf, {"mc_samples": 3}), loc.context)
    fewer.load(tmp_path / "model")
    assert len(fewer.localize(tiny_scene.test[0])) == len(tiny_scene.test[0])
    # ... while a fit option refuses the saved model.
    changed = BayesianPoseNetLocalizer(merge(loc.conf, {"head": {"dropout": 0.1}}), loc.context)
    with pytest.raises(LocbenchError, match="another configuration"):
        changed.load(tmp_path / "model")


def test_localize_before_fit_and_bad_conf(tiny_scene, tmp_path, tiny_conf):
    with pytest.raises(LocbenchError, match="before fit"):
        PoseNetLocalizer(tiny_conf).localize(tiny_scene.test[0])
    bad = merge(PoseNetLocalizer.resolve_conf(tiny_conf), {"input": {"crop": 48}})
    with pytest.raises(ConfigError, match="option PoseNetLocalizer.input.crop: .*must not exceed"):
        PoseNetLocalizer.validate_conf(bad)
    with pytest.raises(ConfigError, match="must not exceed"):
        PoseNetLocalizer(bad)


def test_presets_and_registration(tiny_conf):
    for name, cls in [("posenet", PoseNetLocalizer), ("lstm-reg", LstmRegLocalizer)]:
        loaded = load_localizer_class(name)
        assert issubclass(loaded, cls)
    assert PoseNetLocalizer.default_preset("cpu") == "quick"
    assert LstmLocalizer.default_preset("cuda") == "paper"
    for cls in ALL:
        paper = cls.resolve_conf(preset="paper")
        # default_conf is the paper's setting, but for requiring the ImageNet weights
        assert paper["backbone"]["weights"] == "imagenet"
        assert paper == merge(cls.resolve_conf(), {"backbone": {"weights": "imagenet"}})
        assert paper["input"]["crop"] == 224 and paper["train"]["weight_decay"] == 2e-4
        assert paper["head"]["centre_scale"] == "none"  # the paper regresses metres
        assert paper["train"]["lr_schedule"] == "constant" and paper["train"]["batch_size"] == 20
        quick = cls.resolve_conf(preset="quick")
        assert quick["input"]["crop"] < 224
    assert LstmLocalizer.resolve_conf()["window"] == 3
    assert LstmRegLocalizer.resolve_conf()["loss"]["delta"] == 2e-4
    assert LstmLocalizer.resolve_conf()["loss"]["delta"] == 0.0
    assert BayesianPoseNetLocalizer.resolve_conf()["mc_samples"] == 40


def test_quick_presets_differ_only_in_the_methods_differences():
    """What is not the method's difference is the same for all four quick learners."""
    quick = {cls: cls.resolve_conf(preset="quick") for cls in ALL}
    shared = ("backbone", "input", "precision", "inference_batch")
    for cls, conf in quick.items():
        for key in shared:
            assert conf[key] == quick[PoseNetLocalizer][key], (cls.__name__, key)
        assert conf["head"]["centre_scale"] == "axis"
        for key in ("epochs", "lr", "lr_schedule", "select", "patience", "windows_per_epoch"):
            assert conf["train"][key] == quick[PoseNetLocalizer]["train"][key], (cls, key)
    lstm, posenet = quick[LstmLocalizer], quick[PoseNetLocalizer]
    # about as many frames per Adam step: 7 windows of T = 3 against 20 images
    assert abs(lstm["train"]["batch_size"] * lstm["window"] - posenet["train"]["batch_size"]) <= 1
    # each head a quarter of its paper size
    for cls in (PoseNetLocalizer, LstmLocalizer):
        assert quick[cls]["head"]["hidden"] * 4 == cls.resolve_conf()["head"]["hidden"]


def test_bayesian_posenet_shares_posenets_fit():
    assert BayesianPoseNetLocalizer.fit_shared_with == "posenet"
    for preset in ("quick", "paper"):
        posenet = PoseNetLocalizer.resolve_conf(preset=preset)
        bayesian = BayesianPoseNetLocalizer.resolve_conf({"mc_samples": 7}, preset=preset)
        assert BayesianPoseNetLocalizer.fit_conf(bayesian) == PoseNetLocalizer.fit_conf(posenet)
    other = BayesianPoseNetLocalizer.resolve_conf({"head": {"dropout": 0.2}}, preset="quick")
    assert BayesianPoseNetLocalizer.fit_conf(other) != PoseNetLocalizer.fit_conf(
        PoseNetLocalizer.resolve_conf(preset="quick")
    )


def test_a_model_saved_by_posenet_serves_bayesian_posenet(tiny_scene, tmp_path, tiny_conf):
    extra = {"train": {"epochs": 2}}
    loc = _fit(PoseNetLocalizer, tiny_scene, tmp_path / "work", tiny_conf, extra)
    loc.save(tmp_path / "model")
    bayesian = BayesianPoseNetLocalizer(
        merge(BayesianPoseNetLocalizer.resolve_conf(tiny_conf), {"mc_samples": 5, **extra}),
        loc.context,
    )
    bayesian.load(tmp_path / "model")
    predictions = bayesian.localize(tiny_scene.test[0])
    assert all(p.localized and "uncertainty_m" in p.info for p in predictions)


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_precisions_train_and_predict(precision, tiny_scene, tmp_path, tiny_conf, monkeypatch):
    from baselines.learning import train

    # The bfloat16 path, also where this CPU would only emulate it.
    monkeypatch.setattr(train, "native_bf16", lambda device: True)
    extra = {"precision": precision, "train": {"epochs": 2}}
    loc = _fit(LstmLocalizer, tiny_scene, tmp_path / precision, tiny_conf, extra)
    predictions = loc.localize(tiny_scene.test[0])
    assert all(p.localized for p in predictions)
    bad = merge(PoseNetLocalizer.resolve_conf(tiny_conf), {"precision": "fp16"})
    with pytest.raises(ConfigError, match="option PoseNetLocalizer.precision: expected one of"):
        PoseNetLocalizer.validate_conf(bad)


def test_autocast_follows_the_precision(monkeypatch):
    from baselines.learning import train
    from baselines.learning.train import autocast, channels_last, uses_bf16

    monkeypatch.setattr(train, "native_bf16", lambda device: True)
    assert uses_bf16("cuda", "auto") and not uses_bf16("cpu", "auto")
    assert uses_bf16("cpu", "bf16") and not uses_bf16("cuda", "fp32")
    with autocast("cpu", "bf16"):
        assert torch.is_autocast_enabled("cpu")
        y = torch.nn.functional.linear(torch.ones(2, 3), torch.ones(4, 3))
    assert y.dtype == torch.bfloat16
    with autocast("cpu", "auto"):
        assert not torch.is_autocast_enabled("cpu")
    assert channels_last("cpu", "bf16") and not channels_last("cpu", "fp32")
    with pytest.raises(ValueError, match="unknown precision"):
        uses_bf16("cpu", "fp16")


def test_bf16_falls_back_to_float32_where_it_is_not_native(monkeypatch, tiny_scene, tiny_conf):
    """Emulated bfloat16 is about 10x slower than float32 on an AVX2 CPU: a bf16 request
    there runs float32, says so, and runtime_info records what ran."""
    from baselines.learning import localizers, train
    from baselines.learning.train import autocast, channels_last, uses_bf16

    monkeypatch.setattr(train, "native_bf16", lambda device: False)
    monkeypatch.setattr(localizers, "native_bf16", lambda device: False)
    assert not uses_bf16("cpu", "bf16") and not uses_bf16("cuda", "auto")
    assert not channels_last("cpu", "bf16")
    with autocast("cpu", "bf16"):
        assert not torch.is_autocast_enabled("cpu")
    conf = merge(PoseNetLocalizer.resolve_conf(tiny_conf), {"precision": "bf16"})
    loc = PoseNetLocalizer(conf, RunContext())
    assert loc.runtime_info()["precision"] == "fp32"
    monkeypatch.setattr(train, "native_bf16", lambda device: True)
    assert loc.runtime_info()["precision"] == "bf16"


def test_environment_sets_the_regressor_init(tiny_scene, tiny_conf):
    stds = {}
    for env in ("outdoor", "indoor"):
        torch.manual_seed(0)
        loc = PoseNetLocalizer(tiny_conf, RunContext(environment=env))
        stds[env] = float(loc._head(None, None).regressor.position.weight.detach().std())
    assert stds["outdoor"] == pytest.approx(0.5, rel=0.1)
    assert stds["indoor"] == pytest.approx(0.1, rel=0.1)


def test_centre_scale_modes():
    centres = np.array([[0.0, 0, 1.6], [10, 2, 1.6], [20, 4, 1.6]])
    assert centre_scale(centres, "none") is None
    axis = centre_scale(centres, "axis")
    assert np.allclose(axis, [centres[:, 0].std(), centres[:, 1].std(), 0.01])  # 1 cm floor
    rms = np.sqrt(((centres - centres.mean(0)) ** 2).sum(1).mean())
    assert np.allclose(centre_scale(centres, "global"), rms)


def test_standardized_centres_and_cosine_schedule_train_and_reload(tiny_scene, tmp_path, tiny_conf):
    extra = {
        "head": {"centre_scale": "axis"},
        "train": {**OVERFIT["train"], "lr_schedule": "cosine"},
    }
    loc = _fit(PoseNetLocalizer, tiny_scene, tmp_path / "work", tiny_conf, extra)
    frames = tiny_scene.train_frames
    mean = mean_pose([f.cam_from_world for f in frames])
    mean_t = np.median([translation_error_m(mean, f.cam_from_world) for f in frames])
    sequence = tiny_scene.train[0]
    predictions = loc.localize(sequence)
    assert np.median(_errors(predictions, sequence)[0]) < 0.4 * mean_t
    loc.save(tmp_path / "model")
    other = PoseNetLocalizer(loc.conf, loc.context)
    other.load(tmp_path / "model")
    for p, q in zip(predictions, other.localize(sequence), strict=True):
        assert np.allclose(p.cam_from_world.matrix(), q.cam_from_world.matrix(), atol=1e-6)
    for key, value in (("head", {"centre_scale": "zscore"}), ("train", {"lr_schedule": "step"})):
        bad = merge(PoseNetLocalizer.resolve_conf(tiny_conf), {key: value})
        with pytest.raises(ConfigError, match="expected one of"):
            PoseNetLocalizer.validate_conf(bad)


def _nan_in_network(state):
    key = next(k for k, v in state["network"].items() if v.is_floating_point())
    state["network"][key] = state["network"][key].clone().fill_(float("nan"))
    return f"network tensor '{key}' holds NaN or inf"


def _nan_in_mean_image(state):
    state["normalizer"]["mean_image"] = state["normalizer"]["mean_image"].clone()
    state["normalizer"]["mean_image"][0, 0, 0] = float("nan")
    return "normalizer holds NaN or inf"


def _wrong_shape(state):
    key = next(k for k, v in state["network"].items() if v.ndim == 2)
    state["network"][key] = state["network"][key][:, :-1].clone()
    return f"is unusable \\(.*{key}"


def _missing_entry(state):
    del state["result"]
    return "is unusable \\(.*result"


@pytest.mark.parametrize(
    "break_it", [_nan_in_network, _nan_in_mean_image, _wrong_shape, _missing_entry]
)
def test_a_saved_model_with_bad_tensors_is_refused(tiny_scene, tmp_path, tiny_conf, break_it):
    loc = _fit(PoseNetLocalizer, tiny_scene, tmp_path / "work", tiny_conf, {"train": {"epochs": 1}})
    loc.save(tmp_path / "model")
    state = torch.load(tmp_path / "model" / "model.pt", weights_only=True)
    message = break_it(state)
    torch.save(state, tmp_path / "model" / "model.pt")
    with pytest.raises(LocbenchError, match=rf"saved model .*model.pt.*{message}"):
        PoseNetLocalizer(loc.conf, loc.context).load(tmp_path / "model")


def test_test_windows_is_a_query_option_of_the_lstms(scene_factory, tmp_path, tiny_conf):
    scene = scene_factory(tmp_path / "scene", lengths=(9, 9), size=32)
    conf = merge(LstmLocalizer.resolve_conf(tiny_conf), {"train": {"epochs": 3}})
    blocks_conf = merge(conf, {"test_windows": "blocks"})
    assert LstmLocalizer.fit_conf(blocks_conf) == LstmLocalizer.fit_conf(conf)
    sliding = LstmLocalizer(conf, RunContext(seed=0))
    sliding.fit(scene.train, tmp_path / "fit")
    sliding.save(tmp_path / "model")
    blocks = LstmLocalizer(blocks_conf, RunContext(seed=0))
    blocks.load(tmp_path / "model")  # the same fitted model answers both ways
    a, b = sliding.localize(scene.test[0]), blocks.localize(scene.test[0])
    centres = [np.array([p.cam_from_world.centre for p in preds]) for preds in (a, b)]
    # T = 3: frames 0-2 see the same frames either way; frames 3 and 4 do not
    assert np.allclose(centres[0][:3], centres[1][:3], atol=1e-4)
    assert not np.allclose(centres[0][3:5], centres[1][3:5], atol=1e-4)
    assert all("input_gate_median" in p.info for p in b)
    with pytest.raises(ConfigError, match="test_windows"):
        LstmLocalizer(merge(conf, {"test_windows": "tiles"}))


def _fit_with_feature_cache(scene, tmp_path, cache, tiny_conf, name):
    conf = merge(PoseNetLocalizer.resolve_conf(tiny_conf), {"train": {"epochs": 2}})
    context = RunContext(seed=0, device="cpu", environment=scene.environment, cache_dir=str(cache))
    loc = PoseNetLocalizer(conf, context)
    loc.fit(scene.train, tmp_path / name)  # a fresh fit folder: no checkpoint to resume
    return loc


def _feature_file(cache, name="features.npy"):
    (path,) = (cache / "features").rglob(name)
    return path


def _rewrite_features(path, change) -> None:
    """Replace a feature cache's file ``path`` (its features.npy or state.pt) by
    ``change(contents)``, its manifest rewritten to match: a well-formed entry holding
    the wrong thing."""
    from locbench import store

    if path.suffix == ".npy":
        np.save(path, change(np.load(path)))
    else:
        torch.save(change(torch.load(path, weights_only=True)), path)
    store.write_entry_manifest(path.parent, store.read_json(path.parent / store.CACHE_MANIFEST))


def _half_written(path) -> None:
    """Cut ``path`` in half, the manifest left as it was (an interrupted write)."""
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def test_a_damaged_feature_cache_is_rebuilt_with_one_warning(
    tiny_scene, tmp_path, tiny_conf, caplog
):
    import logging

    from locbench import store

    cache = tmp_path / "cache"
    clean = _fit_with_feature_cache(tiny_scene, tmp_path, cache, tiny_conf, "clean")
    changes = {
        "truncated": ("features.npy", lambda f: _rewrite_features(f, lambda a: a[:-1])),
        "float64": ("features.npy", lambda f: _rewrite_features(f, lambda a: a.astype(float))),
        "half-written": ("features.npy", _half_written),
        "a-list": ("state.pt", lambda f: _rewrite_features(f, lambda s: list(s.values()))),
    }
    for name, (file, change) in changes.items():
        change(_feature_file(cache, file))
        caplog.clear()
        with caplog.at_level(logging.WARNING):
            again = _fit_with_feature_cache(tiny_scene, tmp_path, cache, tiny_conf, name)
        warnings = [r.getMessage() for r in caplog.records if "feature cache" in r.getMessage()]
        assert len(warnings) == 1 and "recomputing" in warnings[0], name
        first, second = clean._network.state_dict(), again._network.state_dict()
        assert all(torch.equal(first[k], second[k]) for k in first), name  # as if clean
        store.verify_entry(_feature_file(cache).parent)  # rebuilt, not left broken


def test_two_valid_feature_caches_exchanged_are_rebuilt_with_one_warning(
    tiny_scene, tmp_path, tiny_conf, caplog
):
    """Seed 0's entry where seed 1's belongs: each manifest matches its own files, and
    names the key it was written for."""
    import logging

    from locbench import store

    cache = tmp_path / "cache"
    conf = merge(PoseNetLocalizer.resolve_conf(tiny_conf), {"train": {"epochs": 2}})

    def fit(seed: int, name: str):
        context = RunContext(seed=seed, device="cpu", environment="outdoor", cache_dir=str(cache))
        loc = PoseNetLocalizer(conf, context)
        loc.fit(tiny_scene.train, tmp_path / name)
        return loc

    clean = fit(0, "clean")
    fit(1, "other")
    a, b = sorted(p.parent for p in (cache / "features").rglob("features.npy"))
    a.rename(tmp_path / "swap")
    b.rename(a)
    (tmp_path / "swap").rename(b)
    with caplog.at_level(logging.WARNING):
        again = fit(0, "again")
    warnings = [r.getMessage() for r in caplog.records if "feature cache" in r.getMessage()]
    assert len(warnings) == 1 and "written for key" in warnings[0], warnings
    first, second = clean._network.state_dict(), again._network.state_dict()
    assert all(torch.equal(first[k], second[k]) for k in first)
    # seed 0's entry rebuilt in its place; seed 1's, not read, still in the wrong one
    keys = [store.read_json(entry / store.CACHE_MANIFEST)["key"] == entry.name for entry in (a, b)]
    assert sorted(keys) == [False, True]


def test_features_read_memory_mapped_train_as_features_kept_in_memory(
    tiny_scene, tmp_path, tiny_conf
):
    """The frozen trunk's outputs written to the cache and read back memory-mapped (by
    the fit that wrote them and by a later one) give the network and the predictions
    of a fit that keeps them in memory (no cache folder)."""
    frozen = {"backbone": {"freeze_until": "inception4e", "cached_crops": 2}}
    conf = merge(tiny_conf, {**frozen, "input": {"resize": 40}, "train": {"epochs": 2}})
    memory = _fit(PoseNetLocalizer, tiny_scene, tmp_path / "memory", conf)
    cache = tmp_path / "cache"
    written = _fit_with_feature_cache(tiny_scene, tmp_path, cache, conf, "written")
    read = _fit_with_feature_cache(tiny_scene, tmp_path, cache, conf, "read")
    features = np.load(_feature_file(cache), mmap_mode="r")
    frames = sum(len(s) for s in tiny_scene.train)
    assert features.shape[:2] == (frames, 3)
    expected = memory._network.state_dict()
    centres = [
        np.array([p.cam_from_world.centre for p in loc.localize(tiny_scene.test[0])])
        for loc in (memory, written, read)
    ]
    for loc, got in zip((written, read), centres[1:], strict=True):
        state = loc._network.state_dict()
        assert all(torch.equal(expected[k], state[k]) for k in expected)
        assert np.array_equal(got, centres[0])

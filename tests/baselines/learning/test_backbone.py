import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from torchvision.models import GoogLeNet_Weights, resnet18
from torchvision.models.googlenet import GoogLeNet

from baselines.learning import PoseNetLocalizer
from baselines.learning import backbone as bb
from locbench.config import merge
from locbench.errors import ConfigError, LocbenchError
from locbench.localizer import RunContext


@pytest.fixture
def no_hub_weights(tmp_path, monkeypatch):
    monkeypatch.setattr(bb, "default_weights_path", lambda: tmp_path / "absent.pth")


@pytest.fixture
def hub(tmp_path, monkeypatch):
    """An empty torch hub cache, downloads allowed, no failure remembered from other tests."""
    monkeypatch.setattr(torch.hub, "_hub_dir", str(tmp_path / "hub"))
    monkeypatch.delenv(bb.OFFLINE_ENV, raising=False)
    monkeypatch.setattr(bb, "_FAILED_DOWNLOADS", {})
    monkeypatch.setattr(bb, "_warned", [])
    return tmp_path / "hub" / "checkpoints"


def serve_weights(monkeypatch, url: str) -> None:
    """Point torchvision's GoogLeNet_Weights.IMAGENET1K_V1 at ``url``."""
    monkeypatch.setattr(GoogLeNet_Weights.IMAGENET1K_V1.value, "url", url)


def test_random_initialization_is_stated(no_hub_weights, tmp_path):
    trunk, info = bb.load_backbone(None)  # LOCBENCH_OFFLINE (tests/conftest.py)
    assert not info.pretrained
    assert info.description.startswith("random initialization")
    assert str(tmp_path / "absent.pth") in info.description
    with torch.no_grad():
        assert trunk.eval()(torch.randn(2, 3, 64, 64)).shape == (2, bb.FEATURE_DIM)
    _, info = bb.load_backbone("random")
    assert not info.pretrained and info.description == "random initialization (requested)"


def test_default_weights_come_through_torchvision_into_the_hub_cache(hub, tmp_path, monkeypatch):
    torch.manual_seed(0)
    net = GoogLeNet(aux_logits=True, init_weights=True)  # the layout of torchvision's file
    served = tmp_path / "server" / "googlenet-00000000.pth"
    served.parent.mkdir()
    torch.save(net.state_dict(), served)
    serve_weights(monkeypatch, served.as_uri())  # a local "download" (file:// URL)
    trunk, info = bb.load_backbone(None)
    assert info.pretrained and "IMAGENET1K_V1" in info.description
    assert (hub / served.name).is_file()  # downloaded into the torch hub cache
    loaded = trunk.stages["inception5b"].branch1.conv.weight
    assert torch.equal(loaded, net.inception5b.branch1.conv.weight)
    served.unlink()  # from now on only the cache has it
    _, again = bb.load_backbone("imagenet")
    assert again.pretrained and again.weights_path == str(hub / served.name)


def test_offline_falls_back_to_random_fast_with_one_warning(hub, monkeypatch, caplog):
    serve_weights(monkeypatch, "http://127.0.0.1:1/googlenet-00000000.pth")  # nothing listens
    started = time.monotonic()
    with caplog.at_level("WARNING", logger=bb.logger.name):
        _, info = bb.load_backbone(None)
        _, info_again = bb.load_backbone(None)
    assert time.monotonic() - started < bb.CONNECT_TIMEOUT_S + 1
    assert not info.pretrained and not info_again.pretrained
    assert "cannot reach 127.0.0.1" in info.description
    warnings = [r for r in caplog.records if r.levelname == "WARNING"]
    assert len(warnings) == 1 and "random initialization" in warnings[0].getMessage()
    assert "\n" not in warnings[0].getMessage()
    with pytest.raises(LocbenchError, match="backbone.weights imagenet: .*cannot be had") as err:
        bb.load_backbone("imagenet")
    assert "\n" not in str(err.value)


def test_offline_switch_never_tries(hub, monkeypatch):
    monkeypatch.setenv(bb.OFFLINE_ENV, "1")
    monkeypatch.setattr(bb, "_reachable", lambda *a: pytest.fail("tried the network"))
    _, info = bb.load_backbone(None)
    assert not info.pretrained and bb.OFFLINE_ENV in info.description


def test_googlenet_weights_are_loaded(tmp_path):
    torch.manual_seed(0)
    net = GoogLeNet(aux_logits=True, init_weights=True)  # the layout of torchvision's file
    path = tmp_path / "googlenet.pth"
    torch.save(net.state_dict(), path)
    trunk, info = bb.load_backbone(str(path))
    assert info.pretrained and info.weights_path == str(path)
    loaded = trunk.stages["inception5b"].branch1.conv.weight
    assert torch.equal(loaded, net.inception5b.branch1.conv.weight)


def test_weights_of_another_architecture_are_rejected(tmp_path):
    path = tmp_path / "resnet.pth"
    torch.save(resnet18().state_dict(), path)
    with pytest.raises(LocbenchError, match="not a torchvision GoogLeNet state dict"):
        bb.load_backbone(str(path))


def test_weights_with_wrong_shapes_are_rejected(tmp_path):
    state = GoogLeNet(aux_logits=False, init_weights=True).state_dict()
    state["conv1.conv.weight"] = torch.zeros(32, 3, 7, 7)
    path = tmp_path / "bad.pth"
    torch.save(state, path)
    with pytest.raises(LocbenchError, match="wrong shape"):
        bb.load_backbone(str(path))


def test_unreadable_or_missing_weights_are_rejected(tmp_path):
    path = tmp_path / "junk.pth"
    path.write_bytes(b"not a torch file")
    with pytest.raises(LocbenchError, match="not a readable torch file"):
        bb.load_backbone(str(path))
    with pytest.raises(LocbenchError, match="does not exist"):
        bb.load_backbone(str(tmp_path / "nothing.pth"))


@pytest.mark.parametrize("cut", ["none", "conv3", "inception4e", "inception5b", "all"])
def test_split_composes_to_the_whole_trunk(no_hub_weights, cut):
    torch.manual_seed(0)
    trunk, _ = bb.load_backbone(None)
    x = torch.randn(2, 3, 64, 64)
    calibrate = [torch.randn(4, 3, 64, 64)]
    bb.calibrate_batchnorm(trunk, calibrate)
    trunk.eval()
    frozen, trainable = trunk.split(cut)
    with torch.no_grad():
        assert torch.allclose(trainable(frozen(x)), trunk(x), atol=1e-6)
    with pytest.raises(LocbenchError, match="freeze_until"):
        trunk.split("layer4")


def test_calibration_makes_random_features_informative_and_fusion_is_exact(no_hub_weights):
    torch.manual_seed(0)
    trunk, _ = bb.load_backbone(None)
    x = torch.randn(6, 3, 64, 64)
    with torch.no_grad():
        before = trunk.eval()(x)
        bb.calibrate_batchnorm(trunk, [x[:3], x[3:]])
        after = trunk.eval()(x)
        fused = bb.fuse_for_inference(trunk)(x)
    assert before.std() < 1e-6  # torchvision's init shrinks activations to nothing
    assert after.std(dim=0).mean() > 0.05
    assert float((fused - after).abs().max()) < 1e-3 * float(after.abs().max())
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in trunk.modules())


def test_the_paper_preset_needs_the_imagenet_weights(no_hub_weights, tmp_path):
    conf = PoseNetLocalizer.resolve_conf(preset="paper")  # offline: tests/conftest.py
    with pytest.raises(ConfigError) as caught:
        PoseNetLocalizer.validate_conf(conf)
    message = str(caught.value)
    assert message.startswith("option ") and "backbone.weights: imagenet: " in message
    assert str(tmp_path / "absent.pth") in message  # where to put them
    assert "--preset quick" in message and "\n" not in message
    # the quick preset goes on (the fit starts from random weights, with a warning)
    PoseNetLocalizer.validate_conf(PoseNetLocalizer.resolve_conf(preset="quick"))


def test_the_paper_preset_without_weights_is_a_one_line_cli_error(cambridge_scene, tmp_path):
    environ = {**os.environ, "TORCH_HOME": str(tmp_path / "torch"), bb.OFFLINE_ENV: "1"}
    tests = Path(__file__).parents[2]
    environ["PYTHONPATH"] = os.pathsep.join([str(tests), environ.get("PYTHONPATH", "")])
    out = subprocess.run(
        [sys.executable, "-m", "locbench", "compare", "--dataset", "cambridge",
         "--root", str(cambridge_scene.root), "--localizers", "posenet,lstm",
         "--preset", "paper", "--out", str(tmp_path / "r"), "--workdir", str(tmp_path / "w")],
        capture_output=True, text=True, env=environ, timeout=300,
    )  # fmt: skip
    assert out.returncode == 2, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr
    assert "backbone.weights" in out.stderr and "--preset quick" in out.stderr
    assert str(tmp_path / "torch" / "hub" / "checkpoints") in out.stderr
    assert not (tmp_path / "r").exists()  # stopped before any job or folder


def test_quick_fits_from_random_weights_saying_so(
    no_hub_weights, tiny_scene, tiny_conf, tmp_path, monkeypatch, caplog
):
    monkeypatch.setattr(bb, "_warned", [])
    conf = merge(
        PoseNetLocalizer.resolve_conf(preset="quick"), merge(tiny_conf, {"train": {"epochs": 1}})
    )
    assert conf["backbone"]["weights"] is None
    loc = PoseNetLocalizer(conf, RunContext(seed=0))
    with caplog.at_level("WARNING"):
        loc.fit(tiny_scene.train, tmp_path / "fit")
    assert "starts from random initialization" in caplog.text
    assert loc.runtime_info()["backbone_weights"].startswith("random initialization")

"""GoogLeNet (torchvision) up to pool5: images (N, 3, H, W) -> features (N, 1024).

torchvision's GoogLeNet is not Caffe's GoogLeNet that the paper used (batch norm, 3x3 in
place of 5x5 convolutions): say so wherever numbers are compared with the paper's.
Weights (``backbone.weights``: unset, ``imagenet``, ``random`` or a path) are loaded by
:func:`load_backbone`, checked before any job by :func:`weights_problem`; what each
value does: docs/methods/baselines.md, "The learners".
"""

from __future__ import annotations

import logging
import os
import socket
import threading
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import urlparse

import torch
from torch import nn

from locbench.errors import LocbenchError

if TYPE_CHECKING:
    from torchvision.models.googlenet import GoogLeNet

# torchvision is imported where a network is built, not here: importing it imports
# torch._dynamo (seconds), which a process that only loads a localizer class (a listing,
# a rerun that reuses every job, an error in the options) does not need.

logger = logging.getLogger(__name__)

# The file torchvision saves GoogLeNet_Weights.IMAGENET1K_V1 as in <hub dir>/checkpoints.
WEIGHTS_FILE_NAME = "googlenet-1378be20.pth"
FEATURE_DIM = 1024
IMAGENET, RANDOM = "imagenet", "random"
CONNECT_TIMEOUT_S = 3.0  # a machine without network gives up on the download this fast
READ_TIMEOUT_S = 60.0  # a stalled download (socket default timeout around the call)
OFFLINE_ENV = "LOCBENCH_OFFLINE"  # "1": never try to download (air-gapped machines, tests)

# Stage names in execution order; ``freeze_until`` names one of them.
STAGES = (
    "conv1",
    "maxpool1",
    "conv2",
    "conv3",
    "maxpool2",
    "inception3a",
    "inception3b",
    "maxpool3",
    "inception4a",
    "inception4b",
    "inception4c",
    "inception4d",
    "inception4e",
    "maxpool4",
    "inception5a",
    "inception5b",
)


def imagenet_weights():
    """torchvision's ImageNet GoogLeNet weights enum member (``IMAGENET1K_V1``)."""
    from torchvision.models import GoogLeNet_Weights

    return GoogLeNet_Weights.IMAGENET1K_V1


def default_weights_path() -> Path:
    """Where torchvision caches the ImageNet GoogLeNet weights (``<hub dir>/checkpoints``)."""
    name = Path(urlparse(imagenet_weights().url).path).name or WEIGHTS_FILE_NAME
    return Path(torch.hub.get_dir()) / "checkpoints" / name


class WeightsUnavailable(Exception):
    """The ImageNet weights are neither in the hub cache nor downloadable now."""


def _reachable(url: str, timeout: float) -> None:
    """Raise WeightsUnavailable unless a TCP connection to the URL's server opens within
    ``timeout`` seconds (name resolution included, which a socket timeout does not bound)."""
    parsed = urlparse(url)
    if parsed.scheme not in ("http", "https"):
        return  # file:// and the like: nothing to reach
    port = parsed.port or (443 if parsed.scheme == "https" else 80)
    outcome: list[BaseException | None] = []

    def connect() -> None:
        try:
            socket.create_connection((parsed.hostname, port), timeout=timeout).close()
            outcome.append(None)
        except OSError as exc:
            outcome.append(exc)

    thread = threading.Thread(target=connect, daemon=True)
    thread.start()
    thread.join(timeout + 0.5)
    if not outcome:
        raise WeightsUnavailable(f"{parsed.hostname} did not answer within {timeout:g} s")
    if outcome[0] is not None:
        raise WeightsUnavailable(f"cannot reach {parsed.hostname} ({outcome[0]})")


# URLs whose download failed in this process: every learner of a run would otherwise try
# again (and warn again); one warning line per process is enough.
_FAILED_DOWNLOADS: dict[str, str] = {}


def fetch_imagenet_state_dict(progress: bool = True) -> tuple[dict[str, torch.Tensor], Path]:
    """The ImageNet state dict and its file, through torchvision's weights API.

    From the torch hub cache when present; else downloaded into it (torchvision's
    progress bar) after checking within ``CONNECT_TIMEOUT_S`` that the server is
    reachable.

    Raises:
        WeightsUnavailable: not cached and not downloadable now (or ``LOCBENCH_OFFLINE``).
    """
    weights = imagenet_weights()
    cached = default_weights_path()
    if not cached.is_file():
        if os.environ.get(OFFLINE_ENV, "") not in ("", "0"):
            raise WeightsUnavailable(
                f"not in the torch hub cache ({cached}) and {OFFLINE_ENV} is set"
            )
        if weights.url in _FAILED_DOWNLOADS:
            raise WeightsUnavailable(_FAILED_DOWNLOADS[weights.url])
        try:
            _reachable(weights.url, CONNECT_TIMEOUT_S)
        except WeightsUnavailable as exc:
            _FAILED_DOWNLOADS[weights.url] = f"not in the torch hub cache ({cached}); {exc}"
            raise WeightsUnavailable(_FAILED_DOWNLOADS[weights.url]) from None
        logger.info("downloading the ImageNet GoogLeNet weights into %s", cached.parent)
    previous = socket.getdefaulttimeout()
    socket.setdefaulttimeout(READ_TIMEOUT_S)
    try:
        state = weights.get_state_dict(progress=progress)
    except Exception as exc:  # URLError, a partial or corrupt file, ...
        reason = f"download of {weights.url} failed ({exc})"
        _FAILED_DOWNLOADS[weights.url] = reason
        raise WeightsUnavailable(reason) from None
    finally:
        socket.setdefaulttimeout(previous)
    return state, cached


@dataclass(frozen=True)
class BackboneInfo:
    """Which weights the backbone started from.

    Attributes:
        pretrained: True when ImageNet weights were loaded.
        description: one line for the run manifest.
        weights_path: the file loaded, or None.
    """

    pretrained: bool
    description: str
    weights_path: str | None


def _read_state_dict(path: Path) -> dict[str, torch.Tensor]:
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # corrupt file, pickle of arbitrary objects, ...
        raise LocbenchError(f"backbone weights {path}: not a readable torch file ({exc})") from None
    if isinstance(obj, dict) and isinstance(obj.get("state_dict"), dict):
        obj = obj["state_dict"]
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise LocbenchError(f"backbone weights {path}: not a state dict of tensors")
    return obj


def _check_architecture(path: Path, state: dict[str, torch.Tensor], net: GoogLeNet) -> None:
    """Raise a LocbenchError unless ``state`` holds every trunk tensor with the right shape."""
    expected = {k: v.shape for k, v in net.state_dict().items()}
    missing = sorted(k for k in expected if k not in state)
    wrong = sorted(
        f"{k} {tuple(state[k].shape)} (expected {tuple(expected[k])})"
        for k in expected
        if k in state and state[k].shape != expected[k]
    )
    if missing or wrong:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing tensors (e.g. {', '.join(missing[:3])})")
        if wrong:
            parts.append(f"{len(wrong)} tensors of the wrong shape (e.g. {'; '.join(wrong[:2])})")
        raise LocbenchError(
            f"backbone weights {path}: not a torchvision GoogLeNet state dict: " + ", ".join(parts)
        )


def load_backbone(weights: str | None = None) -> tuple[GoogLeNetTrunk, BackboneInfo]:
    """The GoogLeNet trunk and where its weights came from.

    Args:
        weights: None (ImageNet when it can be had, else random initialization and
            one warning line), ``imagenet`` (ImageNet or an error), ``random``, or a
            state-dict file of torchvision's GoogLeNet (a path that does not exist is
            an error). See the module docstring.

    Raises:
        LocbenchError: ``imagenet`` and the weights cannot be had, or a bad file.
    """
    from torchvision.models.googlenet import GoogLeNet

    # Built first, so that random initialization draws the same numbers whatever happens.
    net = GoogLeNet(num_classes=1000, aux_logits=False, transform_input=False, init_weights=True)
    if weights == RANDOM:
        return GoogLeNetTrunk(net), BackboneInfo(False, "random initialization (requested)", None)
    if weights is None or weights == IMAGENET:
        try:
            state, path = fetch_imagenet_state_dict(progress=True)
        except WeightsUnavailable as exc:
            if weights == IMAGENET:
                raise LocbenchError(
                    f"backbone.weights imagenet: the ImageNet GoogLeNet weights cannot be had: "
                    f"{exc}; {how_to_get_weights()}"
                ) from None
            if not _warned:
                logger.warning(
                    "no ImageNet weights (%s): the GoogLeNet backbone starts from random "
                    "initialization; results are not comparable with the paper's",
                    exc,
                )
                _warned.append(True)
            info = BackboneInfo(False, f"random initialization (ImageNet weights: {exc})", None)
            return GoogLeNetTrunk(net), info
        where = f"torchvision GoogLeNet_Weights.IMAGENET1K_V1 ({path})"
    else:
        path = Path(weights).expanduser()
        if not path.is_file():
            raise LocbenchError(f"backbone weights {path}: file does not exist")
        state, where = _read_state_dict(path), str(path)
    # The classifier and the auxiliary heads are not part of the trunk.
    state = {k: v for k, v in state.items() if not k.startswith(("aux1.", "aux2."))}
    _check_architecture(path, state, net)
    net.load_state_dict(state, strict=True)
    return GoogLeNetTrunk(net), BackboneInfo(True, f"ImageNet weights from {where}", str(path))


def how_to_get_weights() -> str:
    """One sentence: where the ImageNet weights go, and what runs without them."""
    return (
        f"put torchvision's {imagenet_weights().url} at {default_weights_path()}, "
        "or run without them: --preset quick (random initialization when they are "
        "missing) or --set backbone.weights=random"
    )


def weights_problem(weights: str | None) -> str | None:
    """Why ``backbone.weights`` cannot work, found without loading anything (a file that
    does not exist; ``imagenet`` when the weights are not in the hub cache and cannot be
    downloaded now: ``LOCBENCH_OFFLINE`` is set or the server does not answer within
    ``CONNECT_TIMEOUT_S``), else None. One line naming the cause and the remedy."""
    if weights is None or weights == RANDOM:
        return None
    if weights == IMAGENET:
        cached = default_weights_path()
        if cached.is_file():
            return None
        url = imagenet_weights().url
        if os.environ.get(OFFLINE_ENV, "") not in ("", "0"):
            reason = f"{OFFLINE_ENV} is set"
        elif url in _FAILED_DOWNLOADS:
            reason = _FAILED_DOWNLOADS[url]
        else:
            try:  # bounded: a machine without network answers within the timeout
                _reachable(url, CONNECT_TIMEOUT_S)
                return None
            except WeightsUnavailable as exc:
                _FAILED_DOWNLOADS[url] = f"not in the torch hub cache ({cached}); {exc}"
                reason = str(exc)
        return (
            f"imagenet: the ImageNet GoogLeNet weights are not in the torch hub cache and "
            f"cannot be downloaded ({reason}); {how_to_get_weights()}"
        )
    path = Path(weights).expanduser()
    return None if path.is_file() else f"weights file {path} does not exist"


_warned: list[bool] = []  # the fallback warning is printed once per process


class GoogLeNetTrunk(nn.Module):
    """GoogLeNet from ``conv1`` to ``inception5b``, then global average pooling (pool5).

    Input: (N, 3, H, W) float, normalized; output: (N, 1024). ``split`` cuts it
    into a frozen lower part (whose outputs can be cached) and a trainable rest.
    """

    def __init__(self, net: GoogLeNet):
        super().__init__()
        self.stages = nn.ModuleDict({name: getattr(net, name) for name in STAGES})
        self.pool = nn.AdaptiveAvgPool2d(1)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = images
        for stage in self.stages.values():
            x = stage(x)
        return torch.flatten(self.pool(x), 1)

    def split(self, freeze_until: str) -> tuple[nn.Sequential, nn.Sequential]:
        """(frozen, trainable): stages up to and including ``freeze_until``, and the rest.

        ``freeze_until`` is ``none`` (nothing frozen), ``all`` (everything,
        pool5 included) or a stage name from :data:`STAGES`. The trainable part
        ends with pool5 and flattening, so ``trainable(frozen(x))`` is
        ``forward(x)``.
        """
        if freeze_until == "none":
            cut = 0
        elif freeze_until == "all":
            cut = len(STAGES)
        elif freeze_until in STAGES:
            cut = STAGES.index(freeze_until) + 1
        else:
            known = ", ".join(("none", "all", *STAGES))
            raise LocbenchError(f"backbone.freeze_until {freeze_until!r}: expected one of {known}")
        modules = list(self.stages.values())
        tail: list[nn.Module] = [self.pool, nn.Flatten(1)]
        if cut == len(STAGES):
            return nn.Sequential(*modules, *tail), nn.Sequential()
        return nn.Sequential(*modules[:cut]), nn.Sequential(*modules[cut:], *tail)


@torch.no_grad()
def calibrate_batchnorm(module: nn.Module, batches: Iterable[torch.Tensor]) -> None:
    """Set the BatchNorm running statistics of ``module`` to those of ``batches``.

    A randomly initialized network has running mean 0 / variance 1, which in
    eval mode lets activations shrink layer after layer until the features
    are all but constant; re-estimating the statistics on the training images
    (cumulative average over all batches) makes frozen random features usable.
    """
    norms = [m for m in module.modules() if isinstance(m, nn.BatchNorm2d)]
    if not norms:
        return
    saved = [(m.momentum, m.training) for m in norms]
    was_training = module.training
    module.train()
    for m in norms:
        m.reset_running_stats()
        m.momentum = None  # cumulative moving average
    for batch in batches:
        module(batch)
    for m, (momentum, _) in zip(norms, saved, strict=True):
        m.momentum = momentum
    module.train(was_training)


def fuse_for_inference(module: nn.Module) -> nn.Module:
    """Fold every BatchNorm of a BasicConv2d into its convolution, in place (eval only).

    The fused network computes the same function with one layer less per
    convolution, which is what makes locbench's inference path at least as
    fast as plain torchvision GoogLeNet.
    """
    from torch.nn.utils.fusion import fuse_conv_bn_eval
    from torchvision.models.googlenet import BasicConv2d

    for m in module.modules():
        if isinstance(m, BasicConv2d) and isinstance(m.bn, nn.BatchNorm2d):
            m.conv = fuse_conv_bn_eval(m.conv.eval(), m.bn.eval())
            m.bn = nn.Identity()
    return module


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())

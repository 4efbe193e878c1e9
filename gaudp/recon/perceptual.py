"""LPIPS from weights already on disk: computed when they are there, reported unavailable (with why) when not.

LPIPS needs two sets of weights: an ImageNet backbone (torchvision's VGG16 or AlexNet) and the LPIPS
linear layers calibrated on human judgements. Nothing is downloaded at run time, so both are looked up:

- backbone: the file given as `weights` (`--lpips-weights PATH`), else torch hub's cache
  (`$TORCH_HOME/hub/checkpoints/`, where torchvision keeps `vgg16-397923af.pth` and
  `alexnet-owt-7be5be79.pth`; VGG first, as NoPoSplat's evaluation uses VGG). A given file holds either a
  torchvision model state dict (`features.N.*`; the classifier is ignored) or a whole `lpips.LPIPS` state
  dict (`net.sliceK.N.*` and `linK.model.1.weight`). The network (vgg / alex) is read from the first
  convolution's kernel, not from the file name.
- linear layers: the given file when it has them, else the ones the `lpips` package ships
  (`lpips/weights/v0.1/<net>.pth`).

A given file that cannot serve is an error naming `lpips_weights`: the user asked for LPIPS explicitly.
"""

from __future__ import annotations

import importlib.util
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from gaudp.errors import BadInputError

# torchvision's file names in torch hub's checkpoint cache, in the order they are looked for
HUB_BACKBONES = (("vgg", "vgg16-397923af.pth"), ("alex", "alexnet-owt-7be5be79.pth"))
VGG16_WEIGHTS = HUB_BACKBONES[0][1]
_FIRST_KERNEL = {3: "vgg", 11: "alex"}  # first conv's kernel size -> LPIPS network name
_NUM_LINEAR = 5  # vgg and alex both have five LPIPS layers


@dataclass
class LpipsStatus:
    available: bool
    reason: str
    net: str | None = None  # "vgg" | "alex"
    backbone: str | None = None  # the file the backbone comes from
    linear: str | None = None  # the file the linear layers come from ("" = the backbone file)


def _hub_checkpoints() -> Path:
    return Path(torch.hub.get_dir()) / "checkpoints"


def _package_dir() -> Path | None:
    """The installed `lpips` package's folder, found without importing it (its import pulls in torchvision)."""
    spec = importlib.util.find_spec("lpips")
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations)))


def _package_linear(net: str) -> Path | None:
    pkg = _package_dir()
    path = None if pkg is None else pkg / "weights" / "v0.1" / f"{net}.pth"
    return path if path is not None and path.is_file() else None


def _net_of(state: dict[str, Tensor], key: str) -> str | None:
    w = state.get(key)
    if not isinstance(w, Tensor) or w.dim() != 4 or w.shape[1] != 3:
        return None
    return _FIRST_KERNEL.get(int(w.shape[-1]))


def _read_state(path: Path) -> dict[str, Tensor]:
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - pickle, zip and torch errors all mean "not a weights file"
        raise BadInputError(
            f"{path}: not a torch weights file ({type(e).__name__})", field="lpips_weights"
        ) from None
    if not isinstance(state, dict):
        raise BadInputError(
            f"{path}: holds a {type(state).__name__}, expected a state dict", field="lpips_weights"
        )
    return state


def _split(state: dict[str, Tensor], path: Path) -> tuple[str, dict[str, Tensor], dict[str, Tensor]]:
    """A loaded file -> (net, backbone as lpips `net.` keys without the prefix, linear layers or {})."""
    if "features.0.weight" in state:  # torchvision model: features.N.* -> sliceK.N.* is done at load
        net = _net_of(state, "features.0.weight")
        backbone = {k[len("features.") :]: v for k, v in state.items() if k.startswith("features.")}
        linear: dict[str, Tensor] = {}
    elif "net.slice1.0.weight" in state:  # a whole lpips.LPIPS state dict
        net = _net_of(state, "net.slice1.0.weight")
        backbone = {k.split(".", 2)[2]: v for k, v in state.items() if k.startswith("net.slice")}
        linear = {k: v for k, v in state.items() if k.startswith("lin") and not k.startswith("lins.")}
    else:
        net, backbone, linear = None, {}, {}
    if net is None:
        raise BadInputError(
            f"{path}: not a VGG16 or AlexNet state dict (no 3-channel first convolution of "
            "kernel 3 or 11 under features.0 / net.slice1.0)",
            field="lpips_weights",
        )
    return net, backbone, linear


def lpips_status(weights: str | Path | None = None) -> LpipsStatus:
    """Where LPIPS's weights would come from, or why it cannot run (cheap: nothing is read or imported)."""
    if _package_dir() is None:
        return LpipsStatus(False, "the `lpips` package is not installed (pip install lpips)")
    if weights is not None:
        path = Path(weights)
        if not path.is_file():
            raise BadInputError(f"{path}: no such file", field="lpips_weights")
        return LpipsStatus(True, f"backbone from {path}", backbone=str(path))
    hub = _hub_checkpoints()
    for net, name in HUB_BACKBONES:
        if (hub / name).is_file():
            lin = _package_linear(net)
            if lin is None:
                return LpipsStatus(False, f"the lpips package's {net} linear layers are missing")
            return LpipsStatus(
                True,
                f"lpips {net} from torch hub's cache",
                net=net,
                backbone=str(hub / name),
                linear=str(lin),
            )
    names = " or ".join(n for _, n in HUB_BACKBONES)
    return LpipsStatus(
        False,
        f"no backbone weights: pass --lpips-weights PATH or put {names} in {hub} "
        "(nothing is downloaded at run time)",
    )


class Lpips:
    """LPIPS (normalize=True: images in [0, 1]) with a frozen backbone; built only from files on disk."""

    def __init__(self, device: str | torch.device = "cpu", weights: str | Path | None = None) -> None:
        status = lpips_status(weights)
        if not status.available:
            raise BadInputError(f"lpips: unavailable: {status.reason}")
        import lpips

        path = Path(status.backbone)
        net, backbone, linear = _split(_read_state(path), path)
        lin_from = ""
        if not linear:
            lin_path = _package_linear(net)
            if lin_path is None:
                raise BadInputError(
                    f"{path}: has no LPIPS linear layers and the lpips package ships none for {net}",
                    field="lpips_weights",
                )
            linear, lin_from = _read_state(lin_path), str(lin_path)
        # pretrained=False / pnet_rand=True: build the architecture only; every weight comes from the files
        with warnings.catch_warnings():  # torchvision's notice about lpips's legacy `pretrained=` argument
            warnings.simplefilter("ignore", UserWarning)
            model = lpips.LPIPS(net=net, pretrained=False, pnet_rand=True, verbose=False)
        want = {k.split(".", 1)[1] for k in model.net.state_dict()}  # "sliceK.N.weight" -> "N.weight"
        missing = sorted(want - set(backbone), key=lambda k: int(k.split(".")[0]))
        if missing:
            raise BadInputError(
                f"{path}: {net} backbone lacks {', '.join(missing[:3])}", field="lpips_weights"
            )
        try:
            model.net.load_state_dict({k: backbone[k.split(".", 1)[1]] for k in model.net.state_dict()})
        except RuntimeError as e:  # mis-shaped tensors
            raise BadInputError(
                f"{path}: not a {net} backbone ({str(e).splitlines()[-1].strip()})", field="lpips_weights"
            ) from None
        lin_keys = [f"lin{i}.model.1.weight" for i in range(_NUM_LINEAR)]
        absent = [k for k in lin_keys if k not in linear]
        if absent:
            raise BadInputError(
                f"{lin_from or path}: LPIPS linear layers lack {absent[0]}", field="lpips_weights"
            )
        model.load_state_dict({k: linear[k] for k in lin_keys}, strict=False)
        self.net = model.to(device).eval()
        for p in self.net.parameters():
            p.requires_grad_(False)
        self.status = LpipsStatus(True, f"lpips {net}", net=net, backbone=str(path), linear=lin_from)

    def __call__(self, pred: Tensor, target: Tensor) -> Tensor:
        """(..., 3, H, W) in [0, 1] -> (...). Differentiable in pred (usable as a loss)."""
        if pred.shape != target.shape or pred.dim() < 3 or pred.shape[-3] != 3:
            raise BadInputError(
                f"lpips: expected two (..., 3, H, W) images of one shape, got "
                f"{tuple(pred.shape)} and {tuple(target.shape)}"
            )
        lead = pred.shape[:-3]
        out = self.net(
            pred.reshape(-1, *pred.shape[-3:]), target.reshape(-1, *target.shape[-3:]), normalize=True
        )
        return out.reshape(lead)


def load_lpips(
    device: str | torch.device = "cpu", weights: str | Path | None = None
) -> tuple[Lpips | None, LpipsStatus]:
    """(Lpips, its status) when weights are on disk, else (None, the reason). A bad given file raises."""
    status = lpips_status(weights)
    if not status.available:
        return None, status
    lp = Lpips(device, weights)
    return lp, lp.status

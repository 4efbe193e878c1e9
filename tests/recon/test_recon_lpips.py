"""LPIPS loads from weights files on disk (a given file or torch hub's cache) and scores; without weights it is
unavailable with a reason. The weights here are random and written by the tests: they check the plumbing
(the file's tensors are the ones used, identical images score 0, scores are finite and non-negative),
not what the score means."""

from __future__ import annotations

import pytest
import torch

from gaudp.errors import BadInputError
from gaudp.recon.perceptual import Lpips, load_lpips, lpips_status


def _alexnet_file(path, seed: int = 0):
    """A torchvision AlexNet state dict with random weights (features only: 10 MB instead of 233)."""
    import torchvision

    torch.manual_seed(seed)
    state = {f"features.{k}": v for k, v in torchvision.models.alexnet().features.state_dict().items()}
    torch.save(state, path)
    return state


@pytest.fixture
def empty_hub(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch_home"))
    return tmp_path / "torch_home" / "hub" / "checkpoints"


def test_given_backbone_file_loads_and_scores(tmp_path, empty_hub):
    state = _alexnet_file(tmp_path / "alex.pth")
    lp, status = load_lpips("cpu", tmp_path / "alex.pth")
    assert status.available and status.net == "alex" and status.backbone == str(tmp_path / "alex.pth")
    assert status.linear.endswith("alex.pth") and "lpips" in status.linear  # the package's linear layers
    assert torch.equal(lp.net.net.slice1[0].weight, state["features.0.weight"])
    assert torch.equal(getattr(lp.net.net.slice5, "10").weight, state["features.10.weight"])
    g = torch.Generator().manual_seed(0)
    x, y = torch.rand(2, 3, 3, 32, 40, generator=g), torch.rand(2, 3, 3, 32, 40, generator=g)
    same, diff = lp(x, x), lp(x, y)
    assert same.shape == (2, 3) and torch.allclose(same, torch.zeros(2, 3), atol=1e-6)
    assert torch.isfinite(diff).all() and (diff > 0).all()


def test_hub_cache_is_found_without_a_flag(tmp_path, empty_hub):
    assert not lpips_status().available
    empty_hub.mkdir(parents=True)
    state = _alexnet_file(empty_hub / "alexnet-owt-7be5be79.pth", seed=1)
    status = lpips_status()
    assert (
        status.available
        and status.net == "alex"
        and status.backbone == str(empty_hub / "alexnet-owt-7be5be79.pth")
    )
    lp = Lpips("cpu")  # the no-argument form other callers use
    assert torch.equal(lp.net.net.slice1[0].weight, state["features.0.weight"])


def test_a_whole_lpips_state_dict_brings_its_own_linear_layers(tmp_path, empty_hub):
    import lpips

    torch.manual_seed(2)
    net = lpips.LPIPS(net="alex", pretrained=False, pnet_rand=True, verbose=False)
    for lin in net.lins:
        torch.nn.init.uniform_(lin.model[1].weight, 0.0, 1.0)
    torch.save(net.state_dict(), tmp_path / "lpips_alex.pth")
    lp, status = load_lpips("cpu", tmp_path / "lpips_alex.pth")
    assert status.net == "alex" and status.linear == ""
    assert torch.equal(lp.net.lin2.model[1].weight, net.lin2.model[1].weight)


def test_without_weights_it_is_unavailable_with_the_reason(empty_hub):
    lp, status = load_lpips("cpu")
    assert lp is None and not status.available
    assert "--lpips-weights" in status.reason and str(empty_hub) in status.reason
    with pytest.raises(BadInputError, match="unavailable"):
        Lpips("cpu")


def test_bad_files_are_one_line_errors_naming_the_flag(tmp_path, empty_hub):
    with pytest.raises(BadInputError) as e:
        load_lpips("cpu", tmp_path / "missing.pth")
    assert e.value.field == "lpips_weights"
    (tmp_path / "junk.pth").write_bytes(b"not a weights file")
    with pytest.raises(BadInputError, match="not a torch weights file"):
        load_lpips("cpu", tmp_path / "junk.pth")
    torch.save({"features.0.weight": torch.zeros(64, 3, 5, 5)}, tmp_path / "odd.pth")
    with pytest.raises(BadInputError, match="not a VGG16 or AlexNet"):
        load_lpips("cpu", tmp_path / "odd.pth")
    torch.save({"features.0.weight": torch.zeros(64, 3, 11, 11)}, tmp_path / "part.pth")
    with pytest.raises(BadInputError, match="alex backbone lacks"):
        load_lpips("cpu", tmp_path / "part.pth")


def test_compare_reports_lpips_when_given_weights(tmp_path, empty_hub):
    import math

    from gaudp.recon.compare import compare
    from tests.recon.test_recon_heldout import _ckpt, _store

    _alexnet_file(tmp_path / "alex.pth")
    store = _store(tmp_path / "s", [7000], T=2)
    a = _ckpt(tmp_path / "a.ckpt", stage="pretrain")
    res = compare(
        a,
        a,
        store.path,
        tmp_path / "cmp",
        frames_per_episode=1,
        device="cpu",
        images=0,
        lpips_weights=tmp_path / "alex.pth",
        novel_view=False,
    )
    assert res["lpips"]["available"] and res["lpips"]["net"] == "alex"
    for v in ("ref", "global"):
        assert math.isfinite(res["table"]["a"][f"lpips_{v}"]) and res["table"]["a"][f"lpips_{v}"] >= 0
    assert res["table"]["a"]["lpips_novel"] is None

"""`gaudp-workbench export`: EMA weights in float16, same predictions within rounding, GauDP pairs that move."""

from __future__ import annotations

import shutil

import pytest
import torch
from safetensors.torch import load_file, save_file

from gaudp.errors import CorruptArtifactError
from gaudp.policy.checkpoint import load_policy
from gaudp.types import OBS_K, OBS_RGB, OBS_STATE
from tests.helpers.cli import error_of, invoke, train
from tests.helpers.store import synthetic_store


def _train(tmp_path, kind: str, extra=()):
    data = (
        synthetic_store(tmp_path / "store").path if not (tmp_path / "store").exists() else tmp_path / "store"
    )
    out = tmp_path / f"run_{kind}"
    res = train(kind, data, out, *extra)
    assert res.exit_code == 0, res.output
    return out


def _predict(policy, seed=0):
    g = torch.Generator().manual_seed(seed)
    cfg = policy.cfg
    h, w = cfg.image_size
    obs = {
        OBS_RGB: torch.rand(2, cfg.n_obs_steps, cfg.num_arms, 3, h, w, generator=g),
        OBS_STATE: torch.randn(2, cfg.n_obs_steps, cfg.action_dim, generator=g),
        OBS_K: torch.tensor([[30.0, 0, w / 2], [0, 30.0, h / 2], [0, 0, 1]]).expand(
            2, cfg.n_obs_steps, cfg.num_arms, 3, 3
        ),
    }
    noise = torch.randn(2, cfg.horizon, cfg.action_dim, generator=g)
    return policy.predict_window(
        obs, generator=torch.Generator().manual_seed(1), noise=noise, num_inference_steps=4, sampler="ddim"
    )


def test_export_dp_keeps_ema_predictions_and_drops_optimiser_state(tmp_path):
    run = _train(tmp_path, "dp")
    out = tmp_path / "shipped" / "dp"
    res = invoke(["export", str(run), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "float16" in res.output
    assert sorted(p.name for p in out.iterdir()) == ["meta.json", "model.safetensors"]
    a, meta_a = load_policy(run)
    b, meta_b = load_policy(out)
    assert meta_b["exported"]["weights"] == "ema" and meta_b["step"] == meta_a["step"]
    pa, pb = _predict(a), _predict(b)
    scale = pa.abs().max().item() + 1e-6
    assert (pa - pb).abs().max().item() <= 2e-2 * scale
    # the float32 export is exact
    out32 = tmp_path / "dp32"
    assert invoke(["export", str(run), "--out", str(out32), "--dtype", "float32"]).exit_code == 0
    assert torch.equal(_predict(load_policy(out32)[0]), pa)


def test_export_gaudp_pair_moves_together(tmp_path):
    from gaudp.config import preset
    from gaudp.recon.checkpoint import save_checkpoint
    from gaudp.recon.config import ReconConfig
    from gaudp.recon.model import ReconModel

    torch.manual_seed(0)
    recon = save_checkpoint(tmp_path / "recon_run" / "final.ckpt", ReconModel(preset(ReconConfig, "tiny")))
    run = _train(tmp_path, "gaudp", ["--recon", str(recon)])
    ship = tmp_path / "ship"
    assert invoke(["export", str(recon), "--out", str(ship / "recon")]).exit_code == 0
    res = invoke(["export", str(run), "--out", str(ship / "gaudp")])
    assert "--recon" in error_of(res)
    res = invoke(["export", str(run), "--out", str(ship / "gaudp"), "--recon", str(ship / "recon")])
    assert res.exit_code == 0, res.output
    moved = tmp_path / "elsewhere"
    shutil.move(str(ship), str(moved))
    shutil.rmtree(tmp_path / "recon_run")  # the original reconstructor is gone; the shipped one is used
    policy, meta = load_policy(moved / "gaudp")
    assert meta["recon"]["path"] == "../recon" and policy.reconstructor is not None
    assert meta["recon"]["trained_with"] == str(recon)
    # an export exported again (say as int8) still names the reconstructor the policy was trained with
    again = invoke(
        ["export", str(moved / "gaudp"), "--out", str(moved / "gaudp8"), "--recon", str(moved / "recon")]
    )
    assert again.exit_code == 0, again.output
    assert load_policy(moved / "gaudp8")[1]["recon"]["trained_with"] == str(recon)
    torch.manual_seed(0)
    pa = _predict(load_policy(run, reconstructor=ReconModel(preset(ReconConfig, "tiny")))[0])
    pb = _predict(policy)
    assert (pa - pb).abs().max().item() <= 2e-2 * (pa.abs().max().item() + 1e-6)


def test_int8_rows_round_to_within_half_a_step_of_their_own_scale():
    """Each output row of a matrix or kernel is stored as int8 with its own scale, max |row| / 127: every weight
    comes back within half a step, an all-zero row stays zero, and small tensors are left as they are."""
    from gaudp.export import INT8_SCALE, compact, expand

    g = torch.Generator().manual_seed(0)
    w = torch.randn(64, 32, 3, 3, generator=g) * torch.logspace(-4, 1, 64)[:, None, None, None]
    w[5] = 0.0
    state = {"conv.weight": w, "conv.bias": torch.randn(64, generator=g), "proj": torch.randn(96, 96)}
    stored = compact(state, "int8")
    assert stored["conv.weight"].dtype == torch.int8 and stored["conv.bias"].dtype == torch.float32
    assert stored["conv.weight" + INT8_SCALE].shape == (64, 1, 1, 1)
    back = expand(stored, "in memory")
    assert sorted(back) == sorted(state)
    step = w.abs().flatten(1).amax(1) / 127.0  # per row
    err = (back["conv.weight"] - w).abs().flatten(1).amax(1)
    assert bool((err <= step / 2 * (1 + 1e-5) + 1e-12).all())
    assert torch.equal(back["conv.weight"][5], torch.zeros_like(w[5]))
    assert torch.equal(back["conv.bias"], state["conv.bias"])
    assert stored["proj"].dtype == torch.int8  # 9,216 elements: over the small-tensor limit
    big = compact({"table": torch.randn(8192), "one_row": torch.randn(1, 80, 64)}, "int8")
    assert big["table"].dtype == big["one_row"].dtype == torch.float16  # no rows to scale one by one


def test_an_int8_reconstructor_export_is_half_the_size_and_reconstructs_alike(tmp_path):
    from gaudp.config import preset
    from gaudp.recon.checkpoint import load_checkpoint, save_checkpoint
    from gaudp.recon.config import ReconConfig
    from gaudp.recon.model import ReconModel

    torch.manual_seed(0)
    cfg = preset(ReconConfig, "tiny")
    src = save_checkpoint(tmp_path / "recon_run" / "final.ckpt", ReconModel(cfg))
    for dtype in ("float16", "int8"):
        res = invoke(["export", str(src), "--out", str(tmp_path / f"as_{dtype}"), "--dtype", dtype])
        assert res.exit_code == 0 and res.output.strip().endswith(f"MB, {dtype})"), res.output
    size = {d: (tmp_path / f"as_{d}" / "model.safetensors").stat().st_size for d in ("float16", "int8")}
    stored = load_file(str(tmp_path / "as_int8" / "model.safetensors"))
    assert any(v.dtype == torch.int8 for v in stored.values())
    assert size["int8"] < 0.7 * size["float16"]  # 0.52x at cpu size; the tiny model has more small tensors
    g = torch.Generator().manual_seed(1)
    h, w = cfg.image_height, cfg.image_width
    images = torch.rand(1, 2, 3, h, w, generator=g)
    K = torch.tensor([[0.8 * w, 0, w / 2], [0, 0.8 * w, h / 2], [0, 0, 1.0]]).expand(1, 2, 3, 3)
    with torch.no_grad():
        ref = load_checkpoint(src).model.eval()(images, K)
        q = load_checkpoint(tmp_path / "as_int8").model.eval()(images, K)
    scale = ref.means.abs().max().item()
    assert (ref.means - q.means).abs().max().item() <= 2e-2 * scale
    assert (ref.opacities - q.opacities).abs().max().item() <= 2e-2
    # a file whose int8 rows lost their scales is refused in one line, never loaded as raw integers
    save_file({k: v for k, v in stored.items() if not k.endswith(".int8_scale")}, str(tmp_path / "bad.st"))
    shutil.copytree(tmp_path / "as_int8", tmp_path / "damaged")
    shutil.move(str(tmp_path / "bad.st"), str(tmp_path / "damaged" / "model.safetensors"))
    with pytest.raises(CorruptArtifactError, match="row scales are none"):
        load_checkpoint(tmp_path / "damaged")


def test_an_int8_policy_export_predicts_like_its_weights(tmp_path):
    run = _train(tmp_path, "dp")
    res = invoke(["export", str(run), "--out", str(tmp_path / "dp8"), "--dtype", "int8"])
    assert res.exit_code == 0, res.output
    pa, pb = _predict(load_policy(run)[0]), _predict(load_policy(tmp_path / "dp8")[0])
    assert (pa - pb).abs().max().item() <= 5e-2 * (pa.abs().max().item() + 1e-6)


def test_export_bad_sources_are_one_line_errors(tmp_path):
    res = invoke(["export", str(tmp_path / "nothing"), "--out", str(tmp_path / "o")])
    assert "no such" in error_of(res)
    (tmp_path / "junk").mkdir()
    res = invoke(["export", str(tmp_path / "junk"), "--out", str(tmp_path / "o")])
    assert "neither" in error_of(res)
    run = _train(tmp_path, "dp")
    res = invoke(["export", str(run), "--out", str(tmp_path / "o"), "--dtype", "int4"])
    assert "--dtype" in error_of(res)
    assert not (tmp_path / "o").exists()


@pytest.fixture(autouse=True)
def _cwd(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)

"""What GauDP sees, in a record: two real (tiny, untrained) reconstructors on real LiftBarrier-rf frames fill
per-model Gaussians, per-agent grids and the recon panel; the record round-trips and the app toggles models."""

import copy

import numpy as np
import pytest
import torch

from gaudp.config import preset
from gaudp.errors import BadInputError, MismatchError
from gaudp.evaluate.recon_fields import add_reconstructions
from gaudp.recon import ReconConfig, ReconModel
from workbench.app import views
from workbench.app.record_io import load_record, save_record
from workbench.app.server import AppConfig, start_server
from workbench.rerun_log import write_rrd


def _pixel_error(points: np.ndarray, cam, h: int, w: int) -> np.ndarray:
    """points (h, w, 3) in `cam`'s frame -> (h, w) px distance of their projection (K at h x w) from the centre
    of the pixel each came from."""
    K = np.diag([w / cam.width, h / cam.height, 1.0]) @ np.asarray(cam.K)
    uv = points.astype(np.float64) @ K.T
    uv = uv[..., :2] / uv[..., 2:]
    ys, xs = np.mgrid[0:h, 0:w]
    return np.linalg.norm(uv - np.stack([xs + 0.5, ys + 0.5], -1), axis=-1)


@pytest.fixture(scope="module")
def two_models():
    cfg = preset(ReconConfig, "tiny")
    torch.manual_seed(0)
    pre = ReconModel(cfg).eval()
    torch.manual_seed(1)
    ft = ReconModel(cfg).eval()
    with torch.no_grad():  # a relative pose far from the identity, so view 0's frame and agent 1's differ
        ft.pose_head.mlp[-1].bias.copy_(torch.tensor([0.0, 0.3, 0, 0, 1, 0, 0.3, 0, 0.05]))
    return {"pretrained": pre, "finetuned": ft}


@pytest.fixture(scope="module")
def annotated(lift_barrier_record, two_models):
    rec, _, _ = lift_barrier_record
    rec = copy.deepcopy(rec)
    return add_reconstructions(rec, two_models, every=2, reference_step=3)


def test_fields_grids_and_panel(annotated, two_models):
    rec = annotated
    cfg = two_models["finetuned"].cfg
    h, w, A = cfg.image_height, cfg.image_width, len(rec.agent_names)
    cam0 = np.asarray(rec.cameras["head_camera_agent0"].world_from_cam)
    with_fields = [i for i, s in enumerate(rec.steps) if views.models_at(s)]
    assert with_fields == [0, 2, 3, 4]  # every 2nd step plus the reference step
    for i in with_fields:
        s = rec.steps[i]
        models = views.models_at(s)
        assert list(models) == ["pretrained", "finetuned"]
        for g in models.values():
            assert g["means"].shape == (A, h, w, 3) and g["opacities"].shape == (A, h, w)
            assert all(np.isfinite(v.astype(np.float32)).all() for v in g.values())
        assert not np.allclose(models["pretrained"]["means"], models["finetuned"]["means"])  # two real models
        np.testing.assert_allclose(s.gaussians_frame_world_from, cam0)
        grids = views.dispatched_grids(s, A)
        assert sorted(grids) == list(range(A))
        for a in range(A):
            assert grids[a]["colour"].shape == (h, w, 3) and grids[a]["depth"].shape == (h, w)
            assert grids[a]["scale"].shape == (h, w, 3) and grids[a]["opacity"].shape == (h, w)
            # agent a's grid is view a's own Gaussians from the finetuned model, in agent a's own camera
            # frame: projected with agent a's K they land on the pixels they came from
            ft = models["finetuned"]
            cam = rec.cameras[f"head_camera_agent{a}"]
            assert _pixel_error(grids[a]["position"], cam, h, w).max() < 0.05
            if a == 0:
                np.testing.assert_allclose(
                    grids[a]["position"], ft["means"][a], atol=2e-3
                )  # float16 at <= 4 m
            else:
                assert _pixel_error(ft["means"][a], cam, h, w).mean() > 1.0  # view 0's frame is not agent a's
    assert views.models_at(rec.steps[1]) == {} and rec.steps[1].dispatched is None
    # view 0's Gaussians sit on view 0's pixel rays: projecting them into the camera hits the pixel centres
    g0 = rec.steps[0].info["gaussians_by_model"]["finetuned"]["means"][0].astype(np.float64)
    assert _pixel_error(g0, rec.cameras["head_camera_agent0"], h, w).max() < 0.05

    recon = rec.meta["recon"]
    assert recon["reference_step"] == 3 and recon["novel_view"] == "head_camera_global"
    assert set(recon["inputs"]) == {"head_camera_agent0", "head_camera_agent1"}
    assert set(recon["gt"]) == {"head_camera_agent0", "head_camera_agent1", "head_camera_global"}
    for name in ("pretrained", "finetuned"):
        m = recon["metrics"][name]
        for k in ("psnr", "ssim", "psnr_ref", "psnr_novel", "ssim_ref", "ssim_novel"):
            assert np.isfinite(m[k]), (name, k)
        assert 0 < m["psnr"] < 60 and -1 <= m["ssim"] <= 1
        assert set(recon["renders"][name]) == set(recon["gt"])
        assert recon["renders"][name]["head_camera_global"].shape == (h, w, 3)
    if recon["lpips"]["available"]:
        assert all(np.isfinite(recon["metrics"][n]["lpips"]) for n in recon["metrics"])
    else:
        assert recon["lpips"]["reason"] and recon["metrics"]["finetuned"]["lpips"] is None
    # an untrained model does not render the views it was given perfectly, and the two models differ
    assert recon["metrics"]["pretrained"]["psnr"] != recon["metrics"]["finetuned"]["psnr"]


def test_record_round_trip_app_toggle_and_rrd(annotated, tmp_path):
    path = save_record(annotated, tmp_path / "sample.npz", compress=True)
    back = load_record(path)
    assert back.meta["recon"]["metrics"]["finetuned"]["psnr"] == pytest.approx(
        annotated.meta["recon"]["metrics"]["finetuned"]["psnr"]
    )
    server, app = start_server(back, port=0, config=AppConfig(image_width=64))
    try:
        app.wait_idle()
        assert tuple(app.model_dropdown.options) == ("pretrained", "finetuned")
        assert app.state.model == "finetuned"
        buf_ft = app.splats.buffer.copy()
        app.model_dropdown.value = "pretrained"
        app.wait_idle()
        assert app.state.model == "pretrained" and not np.array_equal(buf_ft, app.splats.buffer)
        assert "pretrained" in app.recon_md.content and "finetuned" in app.recon_md.content
        # inputs (2) + GT (3) + renders of both models (2 x 3)
        assert len(app.recon_images) == 11
        assert len(app.grid_images) == 2
    finally:
        app.close()
        server.stop()
    rrd = write_rrd(back, tmp_path / "sample.rrd")
    from rerun.chunk import RrdReader

    ents = set(RrdReader(rrd).store().schema().entity_paths())
    assert {
        "/world/gaussians/pretrained",
        "/world/gaussians/finetuned",
        "/recon/renders/finetuned/head_camera_global",
    } <= ents


def test_bad_inputs(lift_barrier_record, two_models):
    rec, _, _ = lift_barrier_record
    with pytest.raises(BadInputError, match="every"):
        add_reconstructions(copy.deepcopy(rec), two_models, every=0)
    with pytest.raises(BadInputError, match="^reference_step: "):
        add_reconstructions(copy.deepcopy(rec), two_models, reference_step=99)
    with pytest.raises(BadInputError, match="dispatch_model"):
        add_reconstructions(copy.deepcopy(rec), two_models, dispatch_model="nope")
    other = ReconModel(ReconConfig(image_height=48, image_width=64)).eval()
    with pytest.raises(MismatchError, match="image sizes"):
        add_reconstructions(copy.deepcopy(rec), {"a": two_models["finetuned"], "b": other})


def test_record_cli_adds_reconstructions(lift_barrier_record, two_models, tmp_path):
    from typer.testing import CliRunner

    from gaudp.recon import save_checkpoint
    from workbench.cli import app

    _, _, npz = lift_barrier_record
    pre = save_checkpoint(tmp_path / "pre.ckpt", two_models["pretrained"])
    ft = save_checkpoint(tmp_path / "ft.ckpt", two_models["finetuned"])
    out_npz, out_rrd = tmp_path / "out.npz", tmp_path / "out.rrd"
    r = CliRunner().invoke(
        app,
        [
            "record",
            "--record",
            str(npz),
            "--recon-a",
            str(pre),
            "--recon-b",
            str(ft),
            "--every",
            "3",
            "--npz",
            str(out_npz),
            "--out",
            str(out_rrd),
            "--device",
            "cpu",
        ],
    )
    assert r.exit_code == 0, r.output
    assert "pretrained PSNR" in r.output and "finetuned PSNR" in r.output
    back = load_record(out_npz)
    assert [i for i, s in enumerate(back.steps) if views.models_at(s)] == [0, 3]
    assert back.meta["recon"]["checkpoints"] == {"pretrained": str(pre), "finetuned": str(ft)}
    r = CliRunner().invoke(
        app,
        ["record", "--record", str(npz), "--recon-b", str(tmp_path / "missing.ckpt"), "--out", str(out_rrd)],
    )
    assert r.exit_code == 2 and "--recon-b" in r.output
    r = CliRunner().invoke(app, ["record", "--rollout", "--out", str(out_rrd)])
    assert r.exit_code == 2 and "--task" in r.output

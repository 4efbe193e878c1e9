"""Procedural SAPIEN scenes (real renderer), the cached dataset, episode-store batches, and the CLI end to end."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from gaudp.config import preset
from gaudp.errors import MismatchError
from gaudp.recon.config import ReconConfig
from gaudp.recon.data import EpisodeBatches, SceneBatches, resize_views
from gaudp.recon.scenes import SceneConfig, SceneDataset, generate_scenes, render_scene

CFG = SceneConfig(height=32, width=40, context_views=3, target_views=1, num_scenes=4, scenes_per_shard=2)


@pytest.fixture(scope="module")
def scene():
    return render_scene(CFG, seed=5)


def _reproject(s, a: int, b: int):
    """Pixels of view a with depth, moved into view b: fraction landing on matching depth, colour error."""
    d, K, T = s["depth"][a], s["K"][a], s["world_from_cam"][a]
    H, W = d.shape
    v, u = np.mgrid[:H, :W] + 0.5
    pts = (np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T) * d[..., None]
    world = pts @ T[:3, :3].T + T[:3, 3]
    cfw = np.linalg.inv(s["world_from_cam"][b])
    pc = world @ cfw[:3, :3].T + cfw[:3, 3]
    z = np.where(pc[..., 2] > 1e-6, pc[..., 2], 1e-6)
    uv = (pc[..., :2] / z[..., None]) @ s["K"][b][:2, :2].T + s["K"][b][:2, 2]
    inside = (
        (d > 0)
        & (pc[..., 2] > 0)
        & (uv[..., 0] >= 0)
        & (uv[..., 0] < W)
        & (uv[..., 1] >= 0)
        & (uv[..., 1] < H)
    )
    ui, vi = uv[..., 0].astype(int).clip(0, W - 1), uv[..., 1].astype(int).clip(0, H - 1)
    seen = inside & (np.abs(s["depth"][b][vi, ui] - pc[..., 2]) < 0.02)
    err = (
        np.abs(s["rgb"][a][seen].astype(float) - s["rgb"][b][vi[seen], ui[seen]]).mean()
        if seen.any()
        else np.nan
    )
    return seen.mean(), err


def test_scene_arrays_and_pose_convention(scene):
    assert scene["rgb"].shape == (4, 32, 40, 3) and scene["rgb"].dtype == np.uint8
    assert scene["depth"].shape == (4, 32, 40) and (scene["depth"] > 0).mean() > 0.3
    assert np.allclose(scene["K"][:, 0, 2], 20.0) and np.allclose(scene["K"][:, 1, 2], 16.0)
    R = scene["world_from_cam"][:, :3, :3]
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-5)
    assert scene["rgb"].std() > 10  # not a blank render
    # the depth maps and poses agree: a pixel moved from view a into view b finds the same surface there
    # (checked on the pair that overlaps most; the rig spreads cameras widely)
    best = max((_reproject(scene, a, b) for a in range(4) for b in range(4) if a != b), key=lambda r: r[0])
    assert best[0] > 0.05
    assert best[1] < 25  # mean colour difference (of 255) where the surface is seen in both views


def test_scene_is_deterministic_per_seed(scene):
    again = render_scene(CFG, seed=5)
    assert np.array_equal(again["rgb"], scene["rgb"]) and np.array_equal(again["depth"], scene["depth"])
    assert not np.array_equal(render_scene(CFG, seed=6)["rgb"], scene["rgb"])


def test_generation_resumes_and_refuses_other_config(tmp_path):
    root = tmp_path / "scenes"
    generate_scenes(root, CFG, seed=1, progress=False, max_shards=1)
    assert len(SceneDataset(root)) == 2
    first = (root / "shard_00000.npz").stat().st_mtime_ns
    generate_scenes(root, CFG, seed=1, progress=False)
    assert (root / "shard_00000.npz").stat().st_mtime_ns == first  # done shards are not redone
    ds = SceneDataset(root)
    assert len(ds) == 4
    with pytest.raises(MismatchError, match="another config"):
        generate_scenes(root, dataclasses.replace(CFG, num_scenes=6), seed=1, progress=False)
    mcfg = preset(ReconConfig, "tiny")
    batches = SceneBatches(ds, mcfg)
    b = batches.sample(2, torch.Generator().manual_seed(0))
    assert b.context_rgb.shape[2:] == (3, 32, 40) and 2 <= b.num_context <= 3
    assert b.render_rgb.shape[1] == 4
    assert torch.allclose(b.render_cam0_from_cam[:, 0], torch.eye(4).expand(2, 4, 4), atol=1e-5)
    with pytest.raises(MismatchError, match="model's size"):
        SceneBatches(ds, preset(ReconConfig, "cpu"))


def test_resize_views_scales_intrinsics():
    rgb = np.random.default_rng(0).integers(0, 255, (2, 64, 80, 3), dtype=np.uint8)
    depth = np.ones((2, 64, 80), np.float32)
    K = np.array([[40.0, 0, 40], [0, 40, 32], [0, 0, 1]], np.float32)[None].repeat(2, 0)
    r, d, K2 = resize_views(rgb, depth, K, 32, 40)
    assert r.shape == (2, 32, 40, 3) and d.shape == (2, 32, 40)
    assert np.allclose(K2[0], [[20, 0, 20], [0, 20, 16], [0, 0, 1]])
    assert abs(r.astype(float).mean() - rgb.astype(float).mean()) < 1.0


# --------------------------------------------------------------------------------------------------
# an episode store made of rendered scenes (real store code, real renderer; the arms are not needed here)
# --------------------------------------------------------------------------------------------------


def make_store(path, episodes: int = 3, steps: int = 3, task: str = "ReconFixture", agents: int = 2):
    from gaudp.data.store import Episode, EpisodeStore, StoreSpec

    cams = [f"head_camera_agent{i}" for i in range(agents)] + ["head_camera_global"]
    cfg = SceneConfig(height=64, width=80, context_views=agents, target_views=1, num_scenes=1)
    spec = StoreSpec(
        task=task,
        profile="fast",
        num_arms=agents,
        cameras={c: (64, 80) for c in cams},
        agent_cameras=cams[:agents],
    )
    store = EpisodeStore.create_or_open(path, spec)
    for e in range(episodes):
        s = render_scene(cfg, seed=100 + e)
        rep = lambda a: np.repeat(a[None], steps, 0)  # noqa: E731 - static cameras, static scene
        ep = Episode(
            seed=e,
            success=True,
            rgb={c: rep(s["rgb"][i]) for i, c in enumerate(cams)},
            depth={c: rep(s["depth"][i]) for i, c in enumerate(cams)},
            K={c: rep(s["K"][i]) for i, c in enumerate(cams)},
            world_from_cam={c: rep(s["world_from_cam"][i]) for i, c in enumerate(cams)},
            qpos=np.zeros((steps, agents, 9), np.float32),
            state=np.zeros((steps, 8 * agents), np.float32),
            action=np.zeros((steps, 8 * agents), np.float32),
        )
        store.write_episode(ep)
    return EpisodeStore.open(path)


def test_episode_batches_from_store(tmp_path):
    store = make_store(tmp_path / "store", episodes=2, steps=2)
    cfg = preset(ReconConfig, "tiny")
    eb = EpisodeBatches(store, [0, 1], cfg, frame_stride=1)
    assert len(eb) == 4 and eb.cams[-1] == "head_camera_global"
    b = eb.sample(2, torch.Generator().manual_seed(0))
    assert b.context_rgb.shape == (2, 2, 3, 32, 40) and b.render_rgb.shape == (2, 3, 3, 32, 40)
    assert b.render_depth.max() > 0
    assert torch.allclose(b.render_cam0_from_cam[:, 0], torch.eye(4).expand(2, 4, 4), atol=1e-5)


@pytest.mark.slow
def test_cli_pretrain_finetune_compare(tmp_path):
    from typer.testing import CliRunner

    from workbench.cli import app

    make_store(tmp_path / "store", episodes=3, steps=2)
    run = CliRunner()
    common = ["--preset", "tiny", "--steps", "2", "--no-progress", "--device", "cpu"]
    r = run.invoke(
        app,
        [
            "train-recon",
            "pretrain",
            "--scenes",
            str(tmp_path / "scenes"),
            "--num-scenes",
            "4",
            "--out",
            str(tmp_path / "pre"),
            *common,
        ],
    )
    assert r.exit_code == 0, r.output
    r = run.invoke(
        app,
        [
            "train-recon",
            "finetune",
            "--init",
            str(tmp_path / "pre" / "final.ckpt"),
            "--data",
            str(tmp_path / "store"),
            "--out",
            str(tmp_path / "ft"),
            "--alpha-depth",
            "0.5",
            "--val-ratio",
            "0.34",
            "--frame-stride",
            "1",
            *common,
        ],
    )
    assert r.exit_code == 0, r.output
    lines = (tmp_path / "ft" / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 2 and "l_depth" in json.loads(lines[0])
    r = run.invoke(
        app,
        [
            "compare",
            "--a",
            str(tmp_path / "pre" / "final.ckpt"),
            "--b",
            str(tmp_path / "ft" / "final.ckpt"),
            "--data",
            str(tmp_path / "store"),
            "--out",
            str(tmp_path / "cmp"),
            "--frames",
            "2",
            "--device",
            "cpu",
        ],
    )
    assert r.exit_code == 0, r.output
    res = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    assert res["global_view"]["camera"] == "head_camera_global" and res["frames"] >= 1
    assert not res["novel_view"]["available"]  # a fixture store: no simulator scene to replay
    ft_meta = json.loads((tmp_path / "ft" / "final.ckpt" / "config.json").read_text())
    assert ft_meta["recipe"] == "paper" and ft_meta["train"]["pose_weight"] == 0
    trained = set(ft_meta["trained_seeds"]["ReconFixture"])
    assert res["episode_seeds"] and not trained & set(res["episode_seeds"])
    assert np.isfinite(res["table"]["b"]["psnr_global"])
    assert (tmp_path / "cmp" / "images" / "sample_00.png").is_file()
    assert "unavailable" in r.output or res["lpips"]["available"]


def test_joint_finetune_over_tasks_of_two_and_three_arms(tmp_path):
    """One reconstructor over two tasks' stores: batches of both view counts, seeds recorded per task."""
    from typer.testing import CliRunner

    from gaudp.recon.checkpoint import save_checkpoint
    from gaudp.recon.model import ReconModel
    from workbench.cli import app

    two = make_store(tmp_path / "two", episodes=3, steps=2, task="FixtureTwo", agents=2)
    three = make_store(tmp_path / "three", episodes=3, steps=2, task="FixtureThree", agents=3)
    init = tmp_path / "init.ckpt"
    save_checkpoint(init, ReconModel(preset(ReconConfig, "tiny")), {"stage": "pretrain"})
    args = ["train-recon", "finetune", "--init", str(init), "--preset", "tiny", "--steps", "8"]
    args += ["--frame-stride", "1", "--val-ratio", "0.34", "--no-progress", "--device", "cpu"]
    run = CliRunner()
    r = run.invoke(
        app, [*args, "--data", str(two.path), "--data", str(three.path), "--out", str(tmp_path / "ft")]
    )
    assert r.exit_code == 0, r.output
    views = {json.loads(x)["views"] for x in (tmp_path / "ft" / "metrics.jsonl").read_text().splitlines()}
    assert views == {2, 3}
    meta = json.loads((tmp_path / "ft" / "final.ckpt" / "config.json").read_text())
    assert set(meta["trained_seeds"]) == {"FixtureTwo", "FixtureThree"}
    assert set(meta["train_episodes"]) == {"FixtureTwo", "FixtureThree"}
    for task, store in (("FixtureTwo", two), ("FixtureThree", three)):  # per task: 2 trained, 1 held out
        train_eps, heldout = meta["train_episodes"][task], meta["heldout_episodes"][task]
        assert sorted(train_eps + heldout) == [0, 1, 2] and len(heldout) == 1
        assert set(meta["trained_seeds"][task]) == {store.episodes[e]["seed"] for e in train_eps}

    r = run.invoke(
        app, [*args, "--data", str(two.path), "--out", str(tmp_path / "ft")]
    )  # resume, a task fewer
    assert r.exit_code != 0 and "started on FixtureThree, FixtureTwo, not FixtureTwo" in r.output
    r = run.invoke(
        app, [*args, "--data", str(two.path), "--data", str(two.path), "--out", str(tmp_path / "x")]
    )
    assert r.exit_code != 0 and "more than one store of FixtureTwo" in r.output
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_a_task_env_renders_after_a_pretraining_scene_in_the_same_process():
    """SAPIEN renders on one device per process; pretraining scenes must use the one our envs use."""
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "from gaudp.config import preset\n"
        "from gaudp.recon.scenes import SceneConfig, render_scene\n"
        "from gaudp.sim import get_observation, make_env\n"
        "s = render_scene(preset(SceneConfig, 'tiny'), 0)\n"
        "env = make_env('LiftBarrier-rf', profile='fast', render=True, seed=0)\n"
        "obs = get_observation(env)\n"
        "print('ok', s['rgb'].shape[0], sorted(obs['cameras'])[0])\n"
    )
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-1500:]
    assert out.stdout.strip().splitlines()[-1].startswith("ok ")

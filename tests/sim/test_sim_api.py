"""make_env / profiles / state round trips / low-poly robot / CLI of the simulator room."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

import gaudp.sim as S
from gaudp.errors import BadInputError
from gaudp.sim.robots import ensure_lowpoly_urdf
from workbench.cli import app

TASK = "TwoRobotsStackCube-rf"


def test_tasks_table():
    assert list(S.TASKS) == [
        "LiftBarrier-rf",
        "PlaceFood-rf",
        "TwoRobotsStackCube-rf",
        "CameraAlignment-rf",
        "ThreeRobotsStackCube-rf",
        "TakePhoto-rf",
    ]
    arms = {k: v.num_arms for k, v in S.TASKS.items()}
    assert arms == {
        "LiftBarrier-rf": 2,
        "PlaceFood-rf": 2,
        "TwoRobotsStackCube-rf": 2,
        "CameraAlignment-rf": 3,
        "ThreeRobotsStackCube-rf": 3,
        "TakePhoto-rf": 4,
    }
    for spec in S.TASKS.values():
        assert len(spec.camera_names) == spec.num_arms + 1 and spec.camera_names[-1] == "head_camera_global"
        assert spec.control_freq == 20 and spec.sim_freq in (20, 100)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(task_id="NoSuchTask-rf"), "NoSuchTask-rf.*valid: LiftBarrier-rf"),
        (dict(task_id=TASK, profile="ultra"), "ultra.*valid: paper, fast"),
        (dict(task_id=TASK, sim_backend="tpu"), "tpu.*cpu, gpu, auto"),
    ],
)
def test_make_env_bad_input(kwargs, match):
    with pytest.raises(BadInputError, match=match):
        S.make_env(**kwargs)


def _rollout(env, steps: int = 25):
    spec = S.TASKS[TASK]
    rng = np.random.default_rng(0)
    for _ in range(steps):
        env.step(
            {
                f"panda-{i}": np.r_[np.asarray(a.qpos[:7]) + rng.normal(0, 0.15, 7), rng.uniform(-1, 1)]
                for i, a in enumerate(spec.arms)
            }
        )
    u = env.unwrapped
    return S.get_qpos(env), np.concatenate(
        [np.r_[u.object_pose(k).p, u.object_pose(k).q] for k in sorted(u.objects)]
    )


@pytest.mark.slow
def test_profiles_share_layout_and_physics_and_states_round_trip():
    fast = S.make_env(TASK, profile="fast", render=True, seed=7)
    paper = S.make_env(TASK, profile="paper", render=False, seed=7)  # stock Panda, no renderer
    q_fast, o_fast = _rollout(fast)
    q_paper, o_paper = _rollout(paper)
    np.testing.assert_allclose(q_fast, q_paper, atol=1e-6)
    np.testing.assert_allclose(o_fast, o_paper, atol=1e-6)
    # planning env without a renderer -> state -> rendering env
    state = paper.unwrapped.get_state_dict()
    fast.reset(seed=123)
    fast.unwrapped.set_state_dict(state)
    np.testing.assert_allclose(S.get_qpos(fast), q_paper, atol=1e-6)
    obs = S.get_observation(fast)
    assert obs["cameras"]["head_camera_global"]["rgb"].std() > 5
    # one camera alone renders the same picture as among all of them
    one = S.get_observation(fast, cameras=["head_camera_agent1"])
    assert list(one["cameras"]) == ["head_camera_agent1"]
    for key in ("rgb", "depth"):
        np.testing.assert_array_equal(
            one["cameras"]["head_camera_agent1"][key], obs["cameras"]["head_camera_agent1"][key]
        )
    with pytest.raises(BadInputError, match="no camera head_camera_agent7"):
        S.get_observation(fast, cameras=["head_camera_agent7"])
    with pytest.raises(BadInputError, match="render=True"):
        S.get_observation(paper)
    fast.close()
    paper.close()


def test_lowpoly_urdf_keeps_kinematics_and_drops_visual_meshes():
    from mani_skill import PACKAGE_ASSET_DIR

    low = ET.parse(ensure_lowpoly_urdf()).getroot()
    stock = ET.parse(f"{PACKAGE_ASSET_DIR}/robots/panda/panda_v2.urdf").getroot()
    assert [j.get("name") for j in low.iter("joint")] == [j.get("name") for j in stock.iter("joint")]
    assert ET.tostring(low.find("joint/origin")) == ET.tostring(stock.find("joint/origin"))
    meshes = [m.get("filename") for v in low.iter("visual") for m in v.iter("mesh")]
    assert meshes and all("/collision/" in m and not m.endswith(".glb") for m in meshes)
    assert ensure_lowpoly_urdf().with_suffix(".srdf").exists()


runner = CliRunner()


def test_cli_tasks_lists_all():
    res = runner.invoke(app, ["tasks"])
    assert res.exit_code == 0, res.output
    for tid, spec in S.TASKS.items():
        line = next(ln for ln in res.output.splitlines() if ln.startswith(tid))
        assert f" {spec.num_arms} " in line and str(spec.max_episode_steps) in line


def test_cli_render_writes_rgb_and_depth(tmp_path):
    out = tmp_path / "r"
    res = runner.invoke(
        app,
        [
            "render",
            "--task",
            "LiftBarrier-rf",
            "--seed",
            "2",
            "--out",
            str(out),
            "--width",
            "64",
            "--height",
            "48",
        ],
    )
    assert res.exit_code == 0, res.output
    assert str(out) in res.output
    for cam in S.TASKS["LiftBarrier-rf"].camera_names:
        rgb = cv2.imread(str(out / f"{cam}_rgb.png"), cv2.IMREAD_UNCHANGED)
        depth = cv2.imread(str(out / f"{cam}_depth.png"), cv2.IMREAD_UNCHANGED)
        assert rgb.shape == (48, 64, 3) and depth.dtype == np.uint16 and depth.shape == (48, 64)
        assert 300 < np.median(depth[depth > 0]) < 5000  # millimetres: the table is 0.3-5 m away
        assert (out / f"{cam}_depth_vis.png").exists()
    assert (out / "cameras.json").exists()


@pytest.mark.parametrize(
    "args, needle",
    [
        (["render", "--task", "Nope-rf"], "'Nope-rf'"),
        (["render", "--task", "LiftBarrier-rf", "--profile", "slow"], "'slow'"),
        (["render", "--task", "LiftBarrier-rf", "--robustness", "fog"], "'fog'"),
    ],
)
def test_cli_render_bad_input(tmp_path, args, needle):
    res = runner.invoke(app, [*args, "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.strip().splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and needle in lines[0] and "valid:" in lines[0]


def test_cli_render_unwritable_out(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    res = runner.invoke(app, ["render", "--task", "LiftBarrier-rf", "--out", str(blocker / "sub")])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.strip().splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "--out" in lines[0] and str(blocker / "sub") in lines[0]


def test_cli_render_shows_the_scene_as_eval_perturbs_it(tmp_path):
    """--robustness applies eval's perturbations after the reset: the same seed renders another picture, the
    same again on a second run."""
    args = ["render", "--task", "LiftBarrier-rf", "--seed", "3", "--width", "64", "--height", "48"]
    pert = ["--robustness", "lighting", "--robustness", "distractors"]
    for name, extra in (("clean", []), ("a", pert), ("b", pert)):
        res = runner.invoke(app, [*args, *extra, "--out", str(tmp_path / name)])
        assert res.exit_code == 0, res.output
    cam = S.TASKS["LiftBarrier-rf"].camera_names[0]
    img = {n: cv2.imread(str(tmp_path / n / f"{cam}_rgb.png")).astype(int) for n in ("clean", "a", "b")}
    assert np.abs(img["a"] - img["clean"]).mean() > 2 and np.array_equal(img["a"], img["b"])

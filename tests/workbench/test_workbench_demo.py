"""`make demo`'s defaults: the newest bundled sample, and the shipped policy behind the rollout button."""

from __future__ import annotations

import json

from workbench import demo


def test_demo_serves_the_sample_and_the_shipped_policy(tmp_path, monkeypatch):
    monkeypatch.setattr(demo, "ROOT", tmp_path)
    monkeypatch.chdir(tmp_path)
    assert demo.default_args() == ["--task", "LiftBarrier-rf"]  # nothing shipped: the expert
    (tmp_path / "recordings").mkdir()
    for name in ("sample_A_seed1.npz", "sample_B_seed2.npz"):
        (tmp_path / "recordings" / name).write_bytes(b"")
    assert demo.default_args() == ["--record", "recordings/sample_B_seed2.npz"]
    for name in demo.SHIPPED_POLICIES[::-1]:
        (tmp_path / "checkpoints" / name).mkdir(parents=True)
        (tmp_path / "checkpoints" / name / "meta.json").write_text(json.dumps({}))
    args = demo.default_args()
    assert args[2:] == ["--ckpt", f"checkpoints/{demo.SHIPPED_POLICIES[0]}", "--task", "LiftBarrier-rf"]


def test_shipped_policies_load_with_their_reconstructor():
    """The shipped checkpoints load for their task, and GauDP finds its reconstructor beside it."""
    from gaudp.policy.checkpoint import load_policy

    for name in demo.SHIPPED_POLICIES:  # both are part of the repository (README: evaluation)
        ckpt = demo.ROOT / "checkpoints" / name
        policy, meta = load_policy(ckpt, task="LiftBarrier-rf", num_arms=2)
        assert meta["exported"]["weights"] == "ema"
        assert (policy.reconstructor is not None) == policy.cfg.uses_gaussians


def test_every_shipped_gaudp_loads_for_its_task():
    """`serve --task T` opens checkpoints/gaudp_<T>_cpu: each shipped one loads for its task and arm count with
    the reconstructor its meta names."""
    from gaudp.policy.checkpoint import load_policy
    from gaudp.sim import TASKS
    from workbench.commands.serve import shipped_policy

    shipped = {t: p for t in TASKS if (p := shipped_policy(t)) is not None}
    assert {
        "LiftBarrier-rf",
        "PlaceFood-rf",
        "TwoRobotsStackCube-rf",
        "CameraAlignment-rf",
        "ThreeRobotsStackCube-rf",
        "TakePhoto-rf",
    } <= set(shipped)
    for task, ckpt in shipped.items():
        policy, meta = load_policy(ckpt, task=task, num_arms=TASKS[task].num_arms)
        assert meta["task"] == task and policy.reconstructor is not None

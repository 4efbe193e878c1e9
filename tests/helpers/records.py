"""Episode records for the tests: an analytic table-plane scene (exact depth, known geometry), a tiny record
with a Gaussian field, and, when gaudp.sim provides make_env/get_observation, real simulator steps."""

from __future__ import annotations

import numpy as np

from gaudp.recon.scenes import look_at  # noqa: F401  (re-exported: the tests' camera poses)
from gaudp.types import Camera, EpisodeRecord, StepRecord, intrinsics_from_fov
from workbench.app.depth_gaussians import gaussians_from_depth, stack_views

HOME = np.array([0.0, np.pi / 8, 0.0, -5 * np.pi / 8, 0.0, 3 * np.pi / 4, np.pi / 4])


def plane_depth(cam: Camera) -> np.ndarray:
    """Exact depth (z in camera) of the table plane z = 0 at every pixel centre; 0 where it is not hit."""
    K, T = cam.K, cam.world_from_cam
    ys, xs = np.mgrid[0 : cam.height, 0 : cam.width]
    d = np.stack([(xs + 0.5 - K[0, 2]) / K[0, 0], (ys + 0.5 - K[1, 2]) / K[1, 1], np.ones(xs.shape)], -1)
    dz = d @ T[2, :3]
    with np.errstate(divide="ignore"):
        s = -T[2, 3] / dz
    return np.where(np.isfinite(s) & (s > 0), s, 0).astype(np.float32)


def analytic_record(
    T: int = 12, W: int = 40, H: int = 32, A: int = 2, every: int = 4, fail: bool = True, seed: int = 0
) -> EpisodeRecord:
    """A chequered table seen by A agent cameras + a global one; Gaussians back-projected every `every` steps."""
    rng = np.random.default_rng(seed)
    eyes = [(-0.5, 0.1, 0.4), (0.5, -0.1, 0.4), (0.05, 0.0, 0.7), (0.0, 0.6, 0.5)]
    cams = {}
    for i in range(A):
        cams[f"head_camera_agent{i}"] = Camera(
            intrinsics_from_fov(np.pi / 2, W, H), look_at(eyes[i], (0, 0, 0)), W, H, f"head_camera_agent{i}"
        )
    cams["head_camera_global"] = Camera(
        intrinsics_from_fov(np.pi / 2, W, H), look_at((0.0, -0.7, 0.6), (0, 0, 0)), W, H, "head_camera_global"
    )
    bases = np.tile(np.eye(4), (A, 1, 1))
    for a in range(A):
        ang = np.pi * a
        bases[a, :3, :3] = [[np.cos(ang), -np.sin(ang), 0], [np.sin(ang), np.cos(ang), 0], [0, 0, 1]]
        bases[a, :3, 3] = (-0.6 if a % 2 == 0 else 0.6, 0.2 * (a // 2), 0)
    steps = []
    for t in range(T):
        rgb, depth = {}, {}
        for name, cam in cams.items():
            d = plane_depth(cam)
            ys, xs = np.mgrid[0:H, 0:W]
            img = np.stack([(xs * 255 // W), (ys * 255 // H), np.full(xs.shape, (30 * t) % 255)], -1).astype(
                np.uint8
            )
            img[((xs // 5 + ys // 5) % 2) == 0] //= 2
            rgb[name], depth[name] = img, d
        call = t % every == 0
        agent_cams = [f"head_camera_agent{i}" for i in range(A)]
        g = (
            stack_views([gaussians_from_depth(rgb[c], depth[c], cams[c]) for c in agent_cams])
            if call
            else None
        )
        q = np.concatenate([HOME + 0.02 * t, [0.04, 0.04]])
        chunk = None
        if call:
            chunk = np.concatenate(
                [
                    np.tile(HOME, (A, 8, 1))
                    + 0.05 * np.arange(8)[None, :, None]
                    + rng.normal(0, 0.01, (A, 8, 7)),
                    np.ones((A, 8, 1)),
                ],
                -1,
            )
        steps.append(
            StepRecord(
                step=t,
                rgb=rgb,
                depth=depth,
                qpos=np.tile(q, (A, 1)),
                action=np.tile(np.append(q[:7], 1.0), (A, 1)),
                predicted_chunk=chunk,
                gaussians=g,
                gaussians_frame_world_from=np.eye(4) if call else None,
                success=(not fail) and t >= T - 3,
                policy_latency_s=0.04 + 0.001 * t if call else None,
                info={"failure": "timeout"} if fail and t == T - 1 else {},
            )
        )
    meta = {
        "agent_base_poses": bases,
        "control_dt": 0.05,
        "recon": {
            "metrics": {
                "pretrained": {"psnr": 18.5, "ssim": 0.61, "lpips": 0.42},
                "finetuned": {"psnr": 24.25, "ssim": 0.83, "lpips": 0.17},
            },
            "gt": {"head_camera_agent0": steps[0].rgb["head_camera_agent0"]},
        },
    }
    return EpisodeRecord(
        "Analytic-test",
        seed,
        cams,
        [f"panda-{i}" for i in range(A)],
        steps,
        success=not fail,
        source="test",
        meta=meta,
    )


def sim_record(task: str = "LiftBarrier-rf", steps: int = 6, seed: int = 0, every: int = 2, ta: int = 4):
    """Real simulator steps: reset, then every arm swings about its base while the grippers close.

    Chunks are the next `ta` commanded actions; Gaussians are back-projected from the rendered depth of
    the agent cameras into view 0's frame (the reconstructor's layout). Also returns the sim's TCP
    positions (T, A, 3) so tests can check the forward kinematics against the simulator itself.
    """
    from gaudp.sim import get_observation, make_env

    env = make_env(task, profile="fast", seed=seed)
    u = env.unwrapped
    agents = u.agent.agents
    A = len(agents)
    obs = get_observation(env)
    cams = {
        n: Camera(
            K=c["K"],
            world_from_cam=c["world_from_cam"],
            width=c["rgb"].shape[1],
            height=c["rgb"].shape[0],
            name=n,
        )
        for n, c in obs["cameras"].items()
    }
    agent_cams = [f"head_camera_agent{i}" for i in range(A)]
    q0 = obs["qpos"]
    swing = np.zeros(7)
    swing[0], swing[1] = 0.12, -0.06  # every arm turns about its base and lifts a little each step
    plan = [
        np.concatenate([q0[:, :7] + swing * (t + 1), np.full((A, 1), 1.0 - 2.0 * min(1.0, t / steps))], 1)
        for t in range(steps + ta)
    ]
    bases = []
    for a in agents:
        p = a.robot.pose
        T = np.eye(4)
        from scipy.spatial.transform import Rotation

        w, x, y, z = np.asarray(p.q).reshape(4)
        T[:3, :3] = Rotation.from_quat([x, y, z, w]).as_matrix()
        T[:3, 3] = np.asarray(p.p).reshape(3)
        bases.append(T)
    recs, tcp = [], []
    cam0 = cams[agent_cams[0]]
    for t in range(steps):
        call = t % every == 0
        g = None
        if call:
            g = stack_views(
                [
                    gaussians_from_depth(
                        obs["cameras"][c]["rgb"],
                        obs["cameras"][c]["depth"],
                        cams[c],
                        frame="cam0",
                        world_from_frame=cam0.world_from_cam,
                    )
                    for c in agent_cams
                ]
            )
        tcp.append(np.stack([np.asarray(a.tcp.pose.p).reshape(3) for a in agents]))
        recs.append(
            StepRecord(
                step=t,
                rgb={n: c["rgb"] for n, c in obs["cameras"].items()},
                depth={n: c["depth"] for n, c in obs["cameras"].items()},
                qpos=obs["qpos"],
                action=plan[t],
                predicted_chunk=np.stack(plan[t : t + ta], 1) if call else None,
                gaussians=g,
                gaussians_frame_world_from=cam0.world_from_cam if call else None,
                success=bool(np.asarray(u.evaluate()["success"]).reshape(-1)[0]),
                policy_latency_s=0.01 if call else None,
            )
        )
        env.step({f"panda-{i}": plan[t][i] for i in range(A)})
        obs = get_observation(env)
    env.close()
    rec = EpisodeRecord(
        task,
        seed,
        cams,
        [f"panda-{i}" for i in range(A)],
        recs,
        success=False,
        source="test-sim",
        meta={"agent_base_poses": np.stack(bases), "control_dt": 1.0 / 20},
    )
    return rec, np.stack(tcp)


def tiny_record(T: int = 3, A: int = 2, H: int = 16, W: int = 20, task: str = "LiftBarrier-rf"):
    """A small EpisodeRecord with cameras, images, joints and a Gaussian field (for server / record tests)."""
    rng = np.random.default_rng(0)
    K = np.array([[20.0, 0, W / 2], [0, 20.0, H / 2], [0, 0, 1]])
    pose = np.eye(4)
    pose[:3, 3] = (0.0, 0.0, 1.0)
    pose[:3, :3] = np.diag([1.0, -1.0, -1.0])
    cams = {
        f"head_camera_agent{a}": Camera(
            K=K, world_from_cam=pose, width=W, height=H, name=f"head_camera_agent{a}"
        )
        for a in range(A)
    }
    steps = []
    for t in range(T):
        n = 50
        g = {
            "means": rng.normal(size=(n, 3)).astype(np.float32) * 0.1,
            "quats": np.tile(np.array([1, 0, 0, 0], np.float32), (n, 1)),
            "scales": np.full((n, 3), 0.01, np.float32),
            "opacities": np.full(n, 0.9, np.float32),
            "colors": rng.uniform(size=(n, 3)).astype(np.float32),
        }
        steps.append(
            StepRecord(
                step=t,
                success=t == T - 1,
                rgb={c: rng.integers(0, 255, (H, W, 3), dtype=np.uint8) for c in cams},
                depth={c: np.ones((H, W), np.float32) for c in cams},
                qpos=np.zeros((A, 9), np.float32),
                action=np.zeros((A, 8), np.float32),
                gaussians=g if t == 0 else None,
                gaussians_frame_world_from=np.eye(4) if t == 0 else None,
            )
        )
    return EpisodeRecord(
        task=task,
        seed=0,
        cameras=cams,
        agent_names=[f"panda-{a}" for a in range(A)],
        steps=steps,
        success=True,
        source="test",
    )

"""Data types shared by every room: cameras, Gaussians and the episode record.

Conventions: cameras are OpenCV (x right, y down, z forward); quaternions are
wxyz and unit; Gaussian scales are standard deviations in metres; colours are linear RGB in [0, 1].
Shapes use one vocabulary: B batch, T time, V views, A agents, N Gaussians, H/W image size.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import torch
    from torch import Tensor
else:

    class _LazyTorch:
        """Import torch on first use: the viewer loads records (numpy only) without paying ~2-4 s for torch."""

        def __getattr__(self, name: str):
            module = importlib.import_module("torch")
            globals()["torch"] = module
            return getattr(module, name)

    torch = _LazyTorch()


# --------------------------------------------------------------------------------------------------
# Cameras
# --------------------------------------------------------------------------------------------------


@dataclass
class Camera:
    """A pinhole camera, OpenCV convention. `K` (3, 3) pixels; `world_from_cam` (4, 4) metres.

    Batched use stacks K as (..., 3, 3) and world_from_cam as (..., 4, 4); width/height are shared.
    Arrays may be numpy or torch; `to_torch` converts.
    """

    K: Any
    world_from_cam: Any
    width: int
    height: int
    name: str = ""

    @property
    def cam_from_world(self):
        if isinstance(self.world_from_cam, torch.Tensor):
            return torch.linalg.inv(self.world_from_cam)
        return np.linalg.inv(self.world_from_cam)

    @property
    def position(self):
        return self.world_from_cam[..., :3, 3]

    def to_torch(self, device: str | torch.device = "cpu", dtype: torch.dtype | None = None) -> Camera:
        dtype = dtype or torch.float32
        return replace(
            self,
            K=torch.as_tensor(np.asarray(self.K) if not isinstance(self.K, torch.Tensor) else self.K).to(
                device=device, dtype=dtype
            ),
            world_from_cam=torch.as_tensor(
                np.asarray(self.world_from_cam)
                if not isinstance(self.world_from_cam, torch.Tensor)
                else self.world_from_cam
            ).to(device=device, dtype=dtype),
        )

    def project(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points (N, 3) -> pixel coords (N, 2) and depth (N,) (numpy; for overlays)."""
        cfw = np.linalg.inv(np.asarray(self.world_from_cam, dtype=np.float64))
        pc = points_world @ cfw[:3, :3].T + cfw[:3, 3]
        z = pc[:, 2]
        uv = pc[:, :2] / np.clip(z[:, None], 1e-9, None)
        K = np.asarray(self.K, dtype=np.float64)
        uv = uv @ K[:2, :2].T + K[:2, 2]
        return uv, z


def intrinsics_from_fov(fovy: float, width: int, height: int) -> np.ndarray:
    """K for a vertical field of view (radians), principal point at the image centre."""
    fy = (height / 2.0) / np.tan(fovy / 2.0)
    return np.array([[fy, 0.0, width / 2.0], [0.0, fy, height / 2.0], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------------------------------
# Gaussians
# --------------------------------------------------------------------------------------------------


def quat_to_rotmat(quats: Tensor) -> Tensor:
    """Unit wxyz quaternions (..., 4) -> rotation matrices (..., 3, 3). Normalises first."""
    q = quats / quats.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)


def rotmat_to_quat(R: Tensor) -> Tensor:
    """Rotation matrices (..., 3, 3) -> wxyz unit quaternions (..., 4), w >= 0."""
    m = R
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cands = torch.stack(
        [
            torch.stack(
                [
                    1 + trace,
                    m[..., 2, 1] - m[..., 1, 2],
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 1, 0] - m[..., 0, 1],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[..., 2, 1] - m[..., 1, 2],
                    1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
                    m[..., 0, 1] + m[..., 1, 0],
                    m[..., 0, 2] + m[..., 2, 0],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 0, 1] + m[..., 1, 0],
                    1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2],
                    m[..., 1, 2] + m[..., 2, 1],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[..., 1, 0] - m[..., 0, 1],
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 1, 2] + m[..., 2, 1],
                    1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2],
                ],
                -1,
            ),
        ],
        dim=-2,
    )
    diag = torch.stack([trace, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], -1)
    best = diag.argmax(-1)
    q = torch.gather(cands, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return q * torch.where(q[..., :1] < 0, -1.0, 1.0)


@dataclass
class Gaussians:
    """A field of 3D Gaussians. Leading dims are free: (N,), (B, N), or pixel-aligned (B, V, H, W).

    means (..., 3) metres, quats (..., 4) wxyz unit, scales (..., 3) std-dev metres,
    opacities (...,) in (0, 1), colors (..., 3) linear RGB in [0, 1]. `frame` names the frame the
    means live in ("cam0" for the reconstructor's view-0 camera frame, "world", ...).
    """

    means: Tensor
    quats: Tensor
    scales: Tensor
    opacities: Tensor
    colors: Tensor
    frame: str = "world"
    meta: dict = field(default_factory=dict)

    _TENSORS = ("means", "quats", "scales", "opacities", "colors")

    def __post_init__(self) -> None:
        lead = self.means.shape[:-1]
        expect = {"means": 3, "quats": 4, "scales": 3, "colors": 3}
        for name, last in expect.items():
            t = getattr(self, name)
            if t.shape[:-1] != lead or t.shape[-1] != last:
                raise ValueError(f"Gaussians.{name}: expected shape {(*lead, last)}, got {tuple(t.shape)}")
        if self.opacities.shape != lead:
            raise ValueError(
                f"Gaussians.opacities: expected shape {tuple(lead)}, got {tuple(self.opacities.shape)}"
            )

    # -- shape helpers ------------------------------------------------------------------------
    @property
    def batch_shape(self) -> torch.Size:
        return self.means.shape[:-1]

    @property
    def num(self) -> int:
        return int(np.prod(self.batch_shape)) if len(self.batch_shape) else 1

    @property
    def device(self) -> torch.device:
        return self.means.device

    def map(self, fn) -> Gaussians:
        """Apply `fn` to every tensor field (they keep their trailing dims)."""
        return replace(self, **{n: fn(getattr(self, n), n) for n in self._TENSORS})

    def to(self, device: str | torch.device | None = None, dtype: torch.dtype | None = None) -> Gaussians:
        return self.map(lambda t, _n: t.to(device=device, dtype=dtype))

    def detach(self) -> Gaussians:
        return self.map(lambda t, _n: t.detach())

    def __getitem__(self, index) -> Gaussians:
        """Index the leading dims (e.g. g[b], g[:, v]); trailing parameter dims are kept."""
        return self.map(lambda t, _n: t[index])

    def flatten(self, start_dim: int = 0) -> Gaussians:
        """Flatten leading dims from `start_dim` into one N dim: (B, V, H, W) -> (B, V*H*W) for start_dim=1."""
        nlead = len(self.batch_shape)

        def f(t, n):
            end = nlead - 1
            return t.flatten(start_dim, end) if end > start_dim else t

        return self.map(f)

    def view_grid(self, view: int) -> Gaussians:
        """Pixel-aligned (B, V, H, W) -> the (B, H, W) grid that came from view `view` (dispatch)."""
        if len(self.batch_shape) != 4:
            raise ValueError(
                f"view_grid needs pixel-aligned Gaussians (B, V, H, W), got {tuple(self.batch_shape)}"
            )
        return self.map(lambda t, n: t[:, view])

    @staticmethod
    def cat(items: list[Gaussians], dim: int = 0) -> Gaussians:
        first = items[0]
        return replace(
            first, **{n: torch.cat([getattr(g, n) for g in items], dim=dim) for n in first._TENSORS}
        )

    # -- geometry -----------------------------------------------------------------------------
    def rotmats(self) -> Tensor:
        return quat_to_rotmat(self.quats)

    def covariances(self) -> Tensor:
        """Sigma = R S S^T R^T, shape (..., 3, 3)."""
        R = self.rotmats()
        M = R * self.scales[..., None, :]
        return M @ M.transpose(-1, -2)

    def transform(self, target_from_source: Tensor, frame: str | None = None) -> Gaussians:
        """Rigidly move into another frame. `target_from_source` (4, 4) or (B, 4, 4) for (B, ...)."""
        T = torch.as_tensor(target_from_source, dtype=self.means.dtype, device=self.means.device)
        nlead = len(self.batch_shape)
        if T.dim() == 3:
            T = T.reshape(T.shape[0], *([1] * (nlead - 1)), 4, 4)
        R, t = T[..., :3, :3], T[..., :3, 3]
        means = (R @ self.means[..., None]).squeeze(-1) + t
        quats = rotmat_to_quat(R @ self.rotmats())
        return replace(self, means=means, quats=quats, frame=frame or self.frame)

    def as_dict(self) -> dict[str, Tensor]:
        return {n: getattr(self, n) for n in self._TENSORS}

    def to_numpy(self) -> dict[str, np.ndarray]:
        return {n: getattr(self, n).detach().cpu().numpy() for n in self._TENSORS}

    @classmethod
    def from_numpy(cls, d: dict[str, np.ndarray], frame: str = "world") -> Gaussians:
        return cls(**{n: torch.as_tensor(d[n]) for n in cls._TENSORS}, frame=frame)


# --------------------------------------------------------------------------------------------------
# Episode record: what rollouts and dataset replay produce and what the UI / rerun consume
# --------------------------------------------------------------------------------------------------


@dataclass
class StepRecord:
    """One control step. Images keyed by camera name. Arrays are numpy (UI-facing)."""

    step: int
    rgb: dict[str, np.ndarray]  # (H, W, 3) uint8
    depth: dict[str, np.ndarray] = field(default_factory=dict)  # (H, W) float32 metres
    qpos: np.ndarray | None = None  # (A, 9)
    action: np.ndarray | None = None  # (A, 8) executed
    predicted_chunk: np.ndarray | None = None  # (A, Ta, 8) when a policy call happened at this step
    gaussians: dict[str, np.ndarray] | None = None  # Gaussians.to_numpy() of the flattened field
    gaussians_frame_world_from: np.ndarray | None = None  # (4, 4) world_from_<frame> of the Gaussians
    dispatched: dict[str, np.ndarray] | None = (
        None  # per-agent grids, key "agent{i}/<channel>" -> (H, W[, C])
    )
    success: bool = False
    policy_latency_s: float | None = None
    info: dict[str, Any] = field(default_factory=dict)


@dataclass
class EpisodeRecord:
    """A whole episode: cameras are static per episode (RoboFactory's cameras do not move)."""

    task: str
    seed: int
    cameras: dict[str, Camera]
    agent_names: list[str]
    steps: list[StepRecord] = field(default_factory=list)
    success: bool = False
    source: str = "expert"  # "expert" | "policy:<name>" | "dataset"
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def num_steps(self) -> int:
        return len(self.steps)

    def first_success_step(self) -> int | None:
        for s in self.steps:
            if s.success:
                return s.step
        return None


# --------------------------------------------------------------------------------------------------
# Batch keys shared by the data sampler, the reconstructor and the policies
# --------------------------------------------------------------------------------------------------
# A training batch / policy observation is a dict of tensors with these keys (B batch, To obs steps,
# H horizon, V agent cameras in agent order, A agents; the global camera is not a policy input):
OBS_RGB = "rgb"  # (B, To, V, 3, H, W) float32 in [0, 1]
OBS_DEPTH = "depth"  # (B, To, V, H, W) float32 metres (DP3 and recon finetuning only)
OBS_K = "K"  # (B, To, V, 3, 3) pixel intrinsics at the batch's image size
OBS_WORLD_FROM_CAM = "world_from_cam"  # (B, To, V, 4, 4) (DP3, unify_coords, finetuning only)
OBS_STATE = "state"  # (B, To, A * 8): per arm 7 joint positions + gripper command in [-1, 1]
ACTION = "action"  # (B, H, A * 8): per arm 7 absolute joint targets + gripper in [-1, 1]
ARM_ACTION_DIM = 8

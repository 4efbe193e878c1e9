"""Training batches for the reconstructor, from procedural scenes or from task episodes.

Every batch is a `ReconBatch`: the context images the model sees (RGB + intrinsics only) and the views
the loss renders with their *ground-truth* poses relative to context view 0 (NoPoSplat's recipe; poses
and depth enter here and nowhere at inference). The first V context views are also the first V
render views, so the input views are reconstructed as well as the held-out ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from gaudp.errors import BadInputError, MismatchError
from gaudp.recon.config import ReconConfig


@dataclass
class ReconBatch:
    """context_rgb (B, V, 3, H, W) in [0, 1]; context_K (B, V, 3, 3); render_rgb (B, R, 3, H, W);
    render_depth (B, R, H, W) metres (0 = unknown); render_K (B, R, 3, 3); render_cam0_from_cam (B, R, 4, 4);
    context_cam0_from_cam (B, V, 4, 4) the context views' ground-truth poses (training losses only).
    As collated, the first V of the R render views are the context views; `select_render` may subsample."""

    context_rgb: Tensor
    context_K: Tensor
    render_rgb: Tensor
    render_depth: Tensor
    render_K: Tensor
    render_cam0_from_cam: Tensor
    context_cam0_from_cam: Tensor
    num_heldout: int = 0  # how many of the render views (the last ones) are not context views

    def to(self, device) -> ReconBatch:
        return ReconBatch(
            **{k: v.to(device) if isinstance(v, Tensor) else v for k, v in self.__dict__.items()}
        )

    def select_render(self, k: int, gen: torch.Generator) -> ReconBatch:
        """Keep k render views per sample (rasterizing dominates a CPU step): at least one held-out view
        when there is one, the rest drawn at random; afterwards the last `num_heldout` are held-out."""
        B, R = self.render_rgb.shape[:2]
        V = self.num_context
        if k <= 0 or k >= R:
            return self
        picks = []
        for _ in range(B):
            held = list(range(V, R))
            first = [held[int(torch.randint(len(held), (1,), generator=gen))]] if held else []
            rest = [i for i in range(R) if i not in first]
            rest = [rest[int(j)] for j in torch.randperm(len(rest), generator=gen)[: k - len(first)]]
            sel = sorted(rest) + first  # context picks first, held-out last
            sel = sorted(i for i in sel if i < V) + sorted(i for i in sel if i >= V)
            picks.append(sel)
        idx = torch.tensor(picks)
        n_held = min(int((idx >= V).sum(1).min()), k)

        def take(t: Tensor) -> Tensor:
            shape = idx.shape + (1,) * (t.dim() - 2)
            return torch.gather(t, 1, idx.reshape(shape).expand(B, k, *t.shape[2:]).to(t.device))

        return ReconBatch(
            self.context_rgb,
            self.context_K,
            take(self.render_rgb),
            take(self.render_depth),
            take(self.render_K),
            take(self.render_cam0_from_cam),
            self.context_cam0_from_cam,
            n_held,
        )

    @property
    def num_context(self) -> int:
        return self.context_rgb.shape[1]


def relative_poses(world_from_cam: np.ndarray) -> np.ndarray:
    """(R, 4, 4) world_from_cam -> cam0_from_cam with view 0 the identity."""
    inv0 = np.linalg.inv(world_from_cam[0].astype(np.float64))
    return (inv0[None] @ world_from_cam.astype(np.float64)).astype(np.float32)


def resize_views(
    rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, height: int, width: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Resize (R, h, w, 3) uint8 / (R, h, w) depth / (R, 3, 3) K to (height, width).

    RGB is area-averaged (anti-aliased), depth takes the nearest source sample (never blends a
    foreground edge with the background), K scales rows 0 and 1 (pixel-edge convention).
    """
    h, w = rgb.shape[1:3]
    if (h, w) == (height, width):
        return rgb, depth, K
    t = torch.from_numpy(rgb).permute(0, 3, 1, 2).float()
    rgb_r = (
        F.interpolate(t, size=(height, width), mode="area").round().clamp(0, 255).byte().permute(0, 2, 3, 1)
    )
    ys = np.minimum(((np.arange(height) + 0.5) * h / height).astype(int), h - 1)
    xs = np.minimum(((np.arange(width) + 0.5) * w / width).astype(int), w - 1)
    depth_r = depth[:, ys][:, :, xs]
    S = np.diag([width / w, height / h, 1.0]).astype(np.float32)
    return rgb_r.numpy(), depth_r, (S[None] @ K).astype(np.float32)


def _collate(items: list[dict[str, np.ndarray]], num_context: int) -> ReconBatch:
    rgb = torch.from_numpy(np.stack([it["rgb"] for it in items])).permute(0, 1, 4, 2, 3).float() / 255.0
    depth = torch.from_numpy(np.stack([it["depth"] for it in items])).float()
    K = torch.from_numpy(np.stack([it["K"] for it in items])).float()
    poses = torch.from_numpy(np.stack([relative_poses(it["world_from_cam"]) for it in items]))
    return ReconBatch(
        rgb[:, :num_context],
        K[:, :num_context],
        rgb,
        depth,
        K,
        poses,
        poses[:, :num_context],
        rgb.shape[1] - num_context,
    )


class SceneBatches:
    """Batches from a SceneDataset; each batch draws its context view count in [min_views, max_views]
    so one model serves 2-, 3- and 4-arm setups; the remaining rendered views are held out."""

    def __init__(self, dataset, cfg: ReconConfig) -> None:
        if (dataset.cfg.height, dataset.cfg.width) != (cfg.image_height, cfg.image_width):
            raise MismatchError(
                f"dataset images are {dataset.cfg.height}x{dataset.cfg.width}, the model takes "
                f"{cfg.image_height}x{cfg.image_width}; generate scenes at the model's size",
                field="scenes",
            )
        self.dataset, self.cfg = dataset, cfg
        self.max_context = min(cfg.max_views, dataset.cfg.context_views)
        if self.max_context < cfg.min_views:
            raise MismatchError(
                f"dataset has {dataset.cfg.context_views} context views, model needs >= {cfg.min_views}",
                field="scenes",
            )

    def sample(self, batch_size: int, gen: torch.Generator) -> ReconBatch:
        v = int(torch.randint(self.cfg.min_views, self.max_context + 1, (1,), generator=gen))
        idx = torch.randint(len(self.dataset), (batch_size,), generator=gen).tolist()
        return _collate([self.dataset[i] for i in idx], v)


class EpisodeBatches:
    """Batches from an episode store: the agent cameras (in agent order; view 0 = agent 0's camera) are
    the context, and every camera (the global one included) is rendered. Frames are preloaded at the
    model's size, every `frame_stride`-th step (neighbouring steps are near duplicates)."""

    def __init__(
        self, store, episodes: list[int], cfg: ReconConfig, frame_stride: int = 4, progress: bool = False
    ) -> None:
        spec = store.spec
        self.agent_cams = list(spec.agent_cameras)
        self.cams = self.agent_cams + [c for c in spec.cameras if c not in self.agent_cams]
        v = len(self.agent_cams)
        if not cfg.min_views <= v <= cfg.max_views:
            raise MismatchError(
                f"store has {v} agent cameras, the model takes {cfg.min_views}..{cfg.max_views}", field="data"
            )
        if not episodes:
            raise BadInputError("no episodes selected for reconstruction training", field="data")
        self.num_context = v
        from tqdm.auto import tqdm

        frames: list[dict[str, np.ndarray]] = []
        self.index: list[tuple[int, int]] = []  # (episode index, step) of each frame
        for e in tqdm(episodes, desc="loading episodes", disable=not progress):
            n = int(store.episodes[e]["length"])
            sl = slice(0, n, frame_stride)
            per = {
                key: np.stack([store.read_array(e, f"{key}/{c}", sl) for c in self.cams], 1)
                for key in ("rgb", "depth", "K", "world_from_cam")
            }  # (T', R, ...)
            for t in range(per["rgb"].shape[0]):
                rgb, depth, K = resize_views(
                    per["rgb"][t], per["depth"][t], per["K"][t], cfg.image_height, cfg.image_width
                )
                frames.append(
                    {
                        "rgb": rgb,
                        "depth": depth.astype(np.float16),
                        "K": K,
                        "world_from_cam": per["world_from_cam"][t],
                    }
                )
                self.index.append((e, t * frame_stride))
        self.frames = frames

    def __len__(self) -> int:
        return len(self.frames)

    def item(self, i: int) -> dict[str, np.ndarray]:
        f = self.frames[i]
        return {**f, "depth": f["depth"].astype(np.float32)}

    def sample(self, batch_size: int, gen: torch.Generator) -> ReconBatch:
        idx = torch.randint(len(self.frames), (batch_size,), generator=gen).tolist()
        return _collate([self.item(i) for i in idx], self.num_context)

    def batch_of(self, indices: list[int]) -> ReconBatch:
        return _collate([self.item(i) for i in indices], self.num_context)


class TaskMixture:
    """Batches from several tasks' stores for one joint finetune: each batch comes from one task (a batch
    has one view count, and tasks have 2 to 4 arms), the task drawn uniformly, so every task gets the same
    share of steps whatever its episode lengths (ThreeRobotsStackCube-rf's demos are 5x LiftBarrier-rf's)."""

    def __init__(self, sources: list[EpisodeBatches]) -> None:
        if not sources:
            raise BadInputError("no stores for a joint finetune", field="data")
        self.sources = sources

    def __len__(self) -> int:
        """Frames over every task (sampling weighs tasks equally, not frames)."""
        return sum(len(s) for s in self.sources)

    def sample(self, batch_size: int, gen: torch.Generator) -> ReconBatch:
        k = int(torch.randint(len(self.sources), (1,), generator=gen))
        return self.sources[k].sample(batch_size, gen)

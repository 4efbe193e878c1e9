"""The policy API shared by DP, GauDP, DP3 and the Dense Policies: compute_loss, predict_chunk, select_action
(queues), reset.

A batch / observation is a dict keyed by gaudp.types constants: rgb (B, To, V, 3, H, W) in [0, 1],
state (B, To, A*8), action (B, H, A*8) for training, plus K (B, To, V, 3, 3) for GauDP, and depth
(B, To, V, H, W), K and world_from_cam (B, To, V, 4, 4) for point clouds (dp3, dense3d). V is the agent
cameras in agent order.
What each variant reads, in which frame and fused how, is gaudp.variants. Inputs are never modified. `forward` is `compute_loss` (so DDP wraps it).
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Iterable

import torch
import torch.nn.functional as F
from torch import nn

from gaudp.data.normalizer import LimitsNormalizer
from gaudp.errors import BadInputError
from gaudp.policy.config import GAUSSIAN_CHANNELS, PolicyConfig
from gaudp.policy.diffusion import make_scheduler, randn, sample
from gaudp.policy.dispatch import reconstruct_grids
from gaudp.policy.obs_encoder import ImageObsEncoder, PointObsEncoder
from gaudp.policy.pointcloud import make_point_cloud
from gaudp.policy.unet1d import ConditionalUnet1D
from gaudp.types import ACTION, OBS_DEPTH, OBS_K, OBS_RGB, OBS_STATE, OBS_WORLD_FROM_CAM

GRIDS = "gaussian_grids"  # optional input: precomputed dispatched grids (B, To, V, 14, H, W), un-normalised
POINTS = "points"  # optional input: precomputed DP3 clouds (B, To, P, 3|6), world xyz (+ rgb), un-normalised
PER_VIEW_KEYS = (OBS_RGB, OBS_DEPTH, OBS_K, OBS_WORLD_FROM_CAM, GRIDS)


def _need(batch: dict, key: str, what: str, kind: str) -> torch.Tensor:
    if key not in batch:
        raise BadInputError(f"batch is missing {key!r} {what}, which the {kind} policy needs")
    return batch[key]


def compute_grids(recon, obs: dict, cfg: PolicyConfig) -> torch.Tensor:
    """Reconstruct and dispatch every observation step: -> (B, To, V, 14, H, W) raw grids, each agent's in
    the variant's dispatch frame (its own camera frame for GauDP)."""
    if GRIDS in obs:
        return obs[GRIDS][:, : cfg.n_obs_steps].float()
    if recon is None:
        raise BadInputError(
            "GauDP needs a reconstructor (--recon CKPT) or precomputed 'gaussian_grids' in the batch"
        )
    to = cfg.n_obs_steps
    rgb = _need(obs, OBS_RGB, "(B, To, V, 3, H, W)", "gaudp")[:, :to].float()
    K = _need(obs, OBS_K, "(B, To, V, 3, 3)", "gaudp")[:, :to].float()
    b, to = rgb.shape[:2]  # fewer than To frames is fine (the per-frame cache passes one)
    grids = reconstruct_grids(recon, rgb.flatten(0, 1), K.flatten(0, 1), cfg.image_size, cfg.variant.frame)
    return grids.unflatten(0, (b, to))


def _freeze(module: nn.Module) -> nn.Module:
    module.requires_grad_(False)
    return module.eval()


class PolicyBase(nn.Module):
    """Queues and the public surface; subclasses implement compute_loss and predict_window."""

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.reconstructor: nn.Module | None = None
        self.reset()

    def set_reconstructor(self, recon: nn.Module | None) -> None:
        """Attach the frozen reconstructor (kept out of checkpoints and of the trainable parameters). Agent-frame
        dispatch needs its pose estimate, which a point-map ("xyz") reconstructor does not make."""
        if (
            recon is not None
            and self.cfg.variant.frame == "agent"
            and getattr(getattr(recon, "cfg", None), "other_views", None) == "xyz"
        ):
            raise BadInputError(
                f"{self.cfg.variant.name} dispatches each agent's Gaussians in its own camera frame, which "
                "needs the reconstructor's pose estimate; this reconstructor (other_views='xyz') makes none",
                field="recon",
            )
        self.reconstructor = _freeze(recon) if recon is not None else None

    def train(self, mode: bool = True):
        super().train(mode)
        if self.reconstructor is not None:
            self.reconstructor.eval()
        return self

    def forward(self, batch: dict, generator: torch.Generator | None = None):
        return self.compute_loss(batch, generator)

    def derived_inputs(self, obs: dict) -> dict[str, torch.Tensor]:
        """Inputs that are a fixed function of the raw observation (GauDP's grids, DP3's clouds), per
        observation step; the trainer caches them once per frame (see gaudp.policy.cache)."""
        return {}

    def compute_loss(self, batch: dict, generator: torch.Generator | None = None):
        raise NotImplementedError

    def predict_window(self, obs: dict, generator=None, noise=None, num_inference_steps=None, sampler=None):
        raise NotImplementedError

    @torch.no_grad()
    def predict_chunk(
        self,
        obs: dict,
        generator: torch.Generator | None = None,
        noise: torch.Tensor | None = None,
        num_inference_steps: int | None = None,
        sampler: str | None = None,
    ) -> torch.Tensor:
        """The Ta executed actions (B, Ta, A*8), starting at the current step (window index To - 1)."""
        window = self.predict_window(obs, generator, noise, num_inference_steps, sampler)
        start = self.cfg.action_start
        return window[:, start : start + self.cfg.n_action_steps]

    def reset(self) -> None:
        self._obs_queue: deque[dict] = deque(maxlen=self.cfg.n_obs_steps)
        self._action_queue: deque[torch.Tensor] = deque()
        self.last_chunk: torch.Tensor | None = None
        self.last_grids: torch.Tensor | None = None  # GauDP: the dispatched grids of the last prediction

    def observation_needed(self) -> bool:
        """Whether the next select_action's observation enters a prediction's To-step history.

        The chunk is predicted q steps from now (q = actions still queued) from the last To observations,
        so this step's is read only when q < To; with Ta 6 and To 3 half of all steps need none, and a
        rollout need not render them (select_action(None) then keeps the step's place in the history).
        """
        return not self._obs_queue or len(self._action_queue) < self.cfg.n_obs_steps

    @torch.no_grad()
    def select_action(self, obs: dict | None, generator: torch.Generator | None = None) -> torch.Tensor:
        """One observation step (keys without the To dim, e.g. rgb (B, V, 3, H, W)) -> one action (B, A*8).

        The first observation fills the history; a new chunk is predicted only when the queue is empty.
        obs None: a step whose observation no prediction reads (observation_needed() is False).
        """
        if obs is None and self.observation_needed():
            raise BadInputError(
                "select_action: this step's observation enters the next prediction; None is only for "
                "steps where observation_needed() is False"
            )
        if not self._obs_queue:
            self._obs_queue.extend([obs] * self.cfg.n_obs_steps)
        else:
            self._obs_queue.append(obs)
        if not self._action_queue:
            stacked = {k: torch.stack([o[k] for o in self._obs_queue], dim=1) for k in obs}
            self.last_chunk = self.predict_chunk(stacked, generator)
            self._action_queue.extend(self.last_chunk.unbind(1))
        return self._action_queue.popleft()


class ObservationPolicy(PolicyBase):
    """One global policy over all A arms, observation side: the normaliser, the variant's encoder (DP's
    ResNets, GauDP's fusions or DP3's points) and its global conditioning (B, G). Subclasses add the
    action head, so a diffusion and a dense policy on the same variant see exactly the same features."""

    def __init__(self, cfg: PolicyConfig, reconstructor: nn.Module | None = None) -> None:
        super().__init__(cfg)
        self.normalizer = LimitsNormalizer()  # gaudp.data's: stats live in the state dict once fitted
        self.encoder = PointObsEncoder(cfg) if cfg.uses_points else ImageObsEncoder(cfg, cfg.num_arms)
        if reconstructor is not None:
            self.set_reconstructor(reconstructor)

    # -- observations -> conditioning ----------------------------------------------------------
    def derived_inputs(self, obs: dict) -> dict[str, torch.Tensor]:
        if self.cfg.uses_gaussians:
            return {GRIDS: self.raw_grids(obs)}
        if self.cfg.uses_points:
            return {POINTS: self.raw_points(obs)}
        return {}

    def raw_grids(self, obs: dict) -> torch.Tensor:
        return compute_grids(self.reconstructor, obs, self.cfg)

    def raw_points(self, obs: dict) -> torch.Tensor:
        """World-frame cropped FPS clouds (B, To, P, 3|6) from depth and poses."""
        to, pc = self.cfg.n_obs_steps, self.cfg.points
        if POINTS in obs:
            return obs[POINTS][:, :to].float()
        kind = self.cfg.variant.name
        depth = _need(obs, OBS_DEPTH, "(B, To, V, H, W)", kind)[:, :to].float()
        K = _need(obs, OBS_K, "(B, To, V, 3, 3)", kind)[:, :to].float()
        pose = _need(obs, OBS_WORLD_FROM_CAM, "(B, To, V, 4, 4)", kind)[:, :to].float()
        rgb = _need(obs, OBS_RGB, "(B, To, V, 3, H, W)", kind)[:, :to].float() if pc.use_color else None
        b, to = depth.shape[:2]
        pts = make_point_cloud(
            depth.flatten(0, 1),
            K.flatten(0, 1),
            pose.flatten(0, 1),
            pc.num_points,
            pc.crop_min,
            pc.crop_max,
            None if rgb is None else rgb.flatten(0, 1),
        )
        return pts.unflatten(0, (b, to))

    def _state(self, obs: dict) -> torch.Tensor:
        state = _need(obs, OBS_STATE, "(B, To, A*8)", self.cfg.kind)[:, : self.cfg.n_obs_steps].float()
        if state.shape[1:] != (self.cfg.n_obs_steps, self.cfg.action_dim):
            raise BadInputError(
                f"batch['state']: expected (B, {self.cfg.n_obs_steps}, {self.cfg.action_dim}), "
                f"got {tuple(state.shape)}"
            )
        return self.normalizer.normalize("state", state)

    def _rgb(self, obs: dict) -> torch.Tensor:
        rgb = _need(obs, OBS_RGB, "(B, To, V, 3, H, W)", self.cfg.kind)[:, : self.cfg.n_obs_steps].float()
        expect = (self.cfg.n_obs_steps, self.cfg.num_arms, 3, *self.cfg.image_size)
        if rgb.shape[1:] != expect:
            raise BadInputError(
                f"batch['rgb']: expected (B, {', '.join(map(str, expect))}), got {tuple(rgb.shape)}"
            )
        return rgb

    def encode(
        self, obs: dict, state: torch.Tensor | None = None, image_keep: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Observations (To steps) -> global conditioning (B, G). `state` (B, To, A*8), already normalised,
        replaces obs's (the dense head masks it first); image_keep (B, V): see `image_keep`."""
        self.check_fitted()
        state = self._state(obs) if state is None else state
        if self.cfg.uses_points:
            pts = self.raw_points(obs)
            xyz = self.normalizer.normalize("points", pts[..., :3])
            return self.encoder(state, torch.cat([xyz, pts[..., 3:]], dim=-1))
        rgb = self._rgb(obs) if self.cfg.uses_image else None
        grids = None
        if self.cfg.uses_gaussians:
            raw = self.raw_grids(obs)
            if not self.training:
                self.last_grids = raw[:, -1].detach()  # (B, V, 14, H, W) current step, for the viewer
            # per channel, in the grids' own (..., 14, H, W) layout; contiguous NCHW: the convs are ~1.5x
            # slower otherwise
            grids = self.normalizer.normalize("grid", raw, dim=-3).clamp_(-1.5, 1.5).contiguous()
        return self.encoder(state, rgb, grids, image_keep)

    def image_keep(self, batch_size: int, generator: torch.Generator | None) -> torch.Tensor | None:
        """In training with PolicyConfig.image_dropout > 0: (B, V), 0 for the (sample, camera) pairs whose
        image is blanked, drawn from the step's generator so a resumed run repeats the uninterrupted one;
        None otherwise (every image kept)."""
        p = self.cfg.image_dropout
        if not (self.training and p > 0):
            return None
        views = self.encoder.num_views
        gdev = generator.device if generator is not None else "cpu"
        return torch.rand(batch_size, views, generator=generator, device=gdev) >= p

    def check_fitted(self) -> None:
        if "action" not in self.normalizer:
            raise BadInputError(
                "policy normalizer is not fitted: fit it on the training data or load a checkpoint"
            )

    def action_target(self, batch: dict) -> torch.Tensor:
        """The batch's action window, normalised: (B, H, A*8) in [-1, 1] over the training range."""
        action = _need(batch, ACTION, "(B, H, A*8)", self.cfg.kind)[:, : self.cfg.horizon].float()
        if action.shape[1:] != (self.cfg.horizon, self.cfg.action_dim):
            raise BadInputError(
                f"batch['action']: expected (B, {self.cfg.horizon}, {self.cfg.action_dim}), "
                f"got {tuple(action.shape)}"
            )
        return self.normalizer.normalize("action", action)

    # -- normaliser ------------------------------------------------------------------------------
    @torch.no_grad()
    def fit_normalizer(
        self, batches: Iterable[dict], frames: dict | None = None, max_aux_batches: int = 4
    ) -> None:
        """Fit state/action min-max on every frame (`frames` {state: (N, A*8), action: (N, A*8)}, e.g.
        WindowDataset.all_of) or else on the batches; plus GauDP's per-channel grid range (1-99 %
        quantiles, robust to far pixels) and the clouds' xyz range, from the first few batches."""
        batches = list(batches)
        to, h, d = self.cfg.n_obs_steps, self.cfg.horizon, self.cfg.action_dim
        data = {}
        for key, width in ((OBS_STATE, to), (ACTION, h)):
            if frames is not None and key in frames:
                x = torch.as_tensor(frames[key]).float()
            else:
                x = torch.cat([b[key][:, :width].float().cpu() for b in batches])
            if x.shape[-1] != d:
                raise BadInputError(f"fit_normalizer: {key!r} has {x.shape[-1]} dims, the policy expects {d}")
            data["state" if key == OBS_STATE else "action"] = x.reshape(-1, d)
        aux = batches[:max_aux_batches]
        if self.cfg.uses_gaussians:
            g = torch.cat(
                [self.raw_grids(b).movedim(-3, -1).reshape(-1, GAUSSIAN_CHANNELS).cpu() for b in aux]
            )
            g = g[torch.randperm(g.shape[0], generator=torch.Generator().manual_seed(0))[:200_000]]
            data["grid"] = torch.stack([torch.quantile(g, 0.01, dim=0), torch.quantile(g, 0.99, dim=0)])
        if self.cfg.uses_points:
            data["points"] = torch.cat([self.raw_points(b)[..., :3].reshape(-1, 3).cpu() for b in aux])
        self.normalizer.fit(data)
        self.normalizer.to(next(self.encoder.parameters()).device)


class DiffusionPolicy(ObservationPolicy):
    """The diffusion head (DP, GauDP and its non-local ablations, DP3): a conditional 1-D UNet denoises the
    whole H window from noise, conditioned on the encoder's global vector."""

    def __init__(self, cfg: PolicyConfig, reconstructor: nn.Module | None = None) -> None:
        super().__init__(cfg, reconstructor)
        self.unet = ConditionalUnet1D(cfg.action_dim, self.encoder.out_dim, cfg.unet)
        self._train_scheduler = make_scheduler(cfg.diffusion)

    # -- training -------------------------------------------------------------------------------
    def compute_loss(self, batch: dict, generator: torch.Generator | None = None):
        """Denoising loss over the whole H window (B, H, A*8) -> (scalar loss, metrics)."""
        self.check_fitted()
        x0 = self.action_target(batch)
        b = x0.shape[0]
        cond = self.encode(batch, image_keep=self.image_keep(b, generator))
        noise = randn(tuple(x0.shape), generator, x0.device, x0.dtype)
        gdev = generator.device if generator is not None else x0.device
        t = torch.randint(0, self.cfg.diffusion.num_train_timesteps, (b,), generator=generator, device=gdev)
        t = t.to(x0.device)
        xt = self._train_scheduler.add_noise(x0, noise, t)
        pred = self.unet(xt, t, cond)
        target = noise if self.cfg.diffusion.prediction_type == "epsilon" else x0
        loss = F.mse_loss(pred, target)
        return loss, {"loss": loss.detach()}

    @torch.no_grad()
    def predict_window(self, obs, generator=None, noise=None, num_inference_steps=None, sampler=None):
        """The whole denoised window (B, H, A*8), un-normalised."""
        cond = self.encode(obs)
        shape = (cond.shape[0], self.cfg.horizon, self.cfg.action_dim)
        films = self.unet.film_cache(cond)  # the FiLM layers' global parts, once for every pass
        x = sample(
            lambda x, t, _cond: self.unet(x, t, film_cache=films),
            cond,
            shape,
            self.cfg.diffusion,
            generator=generator,
            noise=noise,
            num_inference_steps=num_inference_steps,
            sampler=sampler,
        )
        return self.normalizer.unnormalize("action", x)


class LocalDiffusionPolicy(PolicyBase):
    """The `local` ablation: one policy per arm on its own view and its own state/action slice.

    GauDP's reconstruction still sees all views (it is run once here and each arm gets its grid).
    """

    def __init__(self, cfg: PolicyConfig, reconstructor: nn.Module | None = None) -> None:
        super().__init__(cfg)
        arm_cfg = dataclasses.replace(cfg, num_arms=1, ablation="none")
        self.arms = nn.ModuleList([DiffusionPolicy(arm_cfg) for _ in range(cfg.num_arms)])
        if reconstructor is not None:
            self.set_reconstructor(reconstructor)

    def derived_inputs(self, obs: dict) -> dict[str, torch.Tensor]:
        return {GRIDS: self._grids(obs)} if self.cfg.uses_gaussians else {}

    def _grids(self, obs: dict) -> torch.Tensor | None:
        return compute_grids(self.reconstructor, obs, self.cfg) if self.cfg.uses_gaussians else None

    def _arm(self, obs: dict, i: int, grids: torch.Tensor | None) -> dict:
        d = self.cfg.arm_dim
        out = {}
        for k, v in obs.items():
            if k in PER_VIEW_KEYS:
                out[k] = v[:, :, i : i + 1]
            elif k in (OBS_STATE, ACTION):
                out[k] = v[..., i * d : (i + 1) * d]
        if grids is not None:
            out[GRIDS] = grids[:, :, i : i + 1]
        return out

    def compute_loss(self, batch: dict, generator: torch.Generator | None = None):
        grids = self._grids(batch)
        losses = [
            arm.compute_loss(self._arm(batch, i, grids), generator)[0] for i, arm in enumerate(self.arms)
        ]
        loss = torch.stack(losses).mean()
        metrics = {"loss": loss.detach(), **{f"loss_arm{i}": x.detach() for i, x in enumerate(losses)}}
        return loss, metrics

    @torch.no_grad()
    def predict_window(self, obs, generator=None, noise=None, num_inference_steps=None, sampler=None):
        grids = self._grids(obs)
        self.last_grids = None if grids is None else grids[:, -1]
        d = self.cfg.arm_dim
        outs = [
            arm.predict_window(
                self._arm(obs, i, grids),
                generator,
                None if noise is None else noise[..., i * d : (i + 1) * d],
                num_inference_steps,
                sampler,
            )
            for i, arm in enumerate(self.arms)
        ]
        return torch.cat(outs, dim=-1)

    @torch.no_grad()
    def fit_normalizer(
        self, batches: Iterable[dict], frames: dict | None = None, max_aux_batches: int = 4
    ) -> None:
        batches = list(batches)
        grids = [self._grids(b) if j < max_aux_batches else None for j, b in enumerate(batches)]
        d = self.cfg.arm_dim
        for i, arm in enumerate(self.arms):
            arm_frames = None
            if frames is not None:
                arm_frames = {k: torch.as_tensor(v)[..., i * d : (i + 1) * d] for k, v in frames.items()}
            arm.fit_normalizer(
                [self._arm(b, i, g) for b, g in zip(batches, grids, strict=True)], arm_frames, max_aux_batches
            )


def build_policy(cfg: PolicyConfig, reconstructor: nn.Module | None = None) -> PolicyBase:
    """The policy `cfg` describes; GauDP variants that use Gaussians need `reconstructor` to run."""
    if cfg.variant.local:
        return LocalDiffusionPolicy(cfg, reconstructor)
    if cfg.head == "dense":
        from gaudp.policy.dense import DensePolicy  # it builds on ObservationPolicy, defined here

        return DensePolicy(cfg, reconstructor)
    return DiffusionPolicy(cfg, reconstructor)


def count_parameters(policy: nn.Module, trainable_only: bool = False) -> int:
    """Parameters of the policy itself; the frozen reconstructor is never counted."""
    return sum(
        p.numel()
        for n, p in policy.named_parameters()
        if not n.startswith("reconstructor.") and (p.requires_grad or not trainable_only)
    )

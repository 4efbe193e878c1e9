"""Dense Policy (Su et al. 2025, "Bidirectional Autoregressive Learning of Actions"): the action window is
grown coarse to fine instead of denoised.

A latent sequence starts as one token (B, 1, D) of zeros. Each level doubles it by linear interpolation
in time, then one transformer encoder refines every token at once (no causal mask: each token attends
to all the others, earlier and later, and to the conditioning tokens). With H 8 the lengths go
1 -> 2 -> 4 -> 8, one refinement per level, the length-1 level included so that even a one-step
horizon is predicted; a horizon that is not a power of two grows to the next one and is cropped. The
same encoder (shared weights) runs at every level, as in the authors' head, and a linear layer maps
the last level's first H tokens to actions. Training regresses the normalised window with MSE; a
prediction is that same single pass, so a policy call costs one expansion, not a sampling loop.

Conditioning: two tokens, as in the authors' head. The observation token is the encoder's global vector
(DP's ResNets or DP3's point encoder, unchanged, so a dense policy and its diffusion pair see the same
features) projected to D; the state token is the current step's state projected to D. A share of the
state entries is zeroed (DenseConfig.state_mask_ratio) before both, in training and at inference, as
the authors do; the masks come from the call's generator, so a seeded prediction is reproducible.

Positions are ours: an action token's sinusoidal code is that of the (fractional) step it stands for.
Linear interpolation with align_corners=False keeps cell centres fixed, so token j of a length-L level
stands for step (j + 0.5) * P / L - 0.5 of the padded window P: a time has one code whatever the level,
and the last level's tokens sit on the steps 0 .. P-1 themselves. A learned level embedding says how
coarse the sequence is, and a learned type embedding tells the two conditioning tokens apart.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from gaudp.errors import BadInputError
from gaudp.policy.config import DenseConfig, PolicyConfig
from gaudp.policy.policy import ObservationPolicy

NUM_COND_TOKENS = 2  # observation, state


def level_lengths(horizon: int) -> list[int]:
    """Sequence lengths of the expansion: 1, 2, 4, ... up to the first power of two >= horizon."""
    lengths = [1]
    while lengths[-1] < horizon:
        lengths.append(2 * lengths[-1])
    return lengths


def upsample2x(x: torch.Tensor) -> torch.Tensor:
    """(B, L, D) -> (B, 2L, D) by linear interpolation in time (cell centres kept fixed)."""
    return F.interpolate(x.transpose(1, 2), scale_factor=2, mode="linear", align_corners=False).transpose(
        1, 2
    )


def time_codes(length: int, padded: int, dim: int, device=None) -> torch.Tensor:
    """Sinusoidal codes (length, dim) of the steps the tokens of a length-`length` level stand for."""
    t = (torch.arange(length, device=device, dtype=torch.float32) + 0.5) * (padded / length) - 0.5  # (L,)
    freq = torch.exp(-math.log(10_000.0) * torch.arange(0, dim, 2, device=device, dtype=torch.float32) / dim)
    angle = t[:, None] * freq[None]  # (L, D/2)
    return torch.cat([angle.sin(), angle.cos()], dim=-1)  # (L, D)


class DenseHead(nn.Module):
    """Conditioning (B, G) + state (B, S) -> action window (B, H, Da), grown coarse to fine."""

    def __init__(
        self, cond_dim: int, state_dim: int, action_dim: int, horizon: int, cfg: DenseConfig
    ) -> None:
        super().__init__()
        d = cfg.d_model
        self.horizon = horizon
        self.lengths = level_lengths(horizon)
        self.obs_proj = nn.Linear(cond_dim, d)
        self.state_proj = nn.Linear(state_dim, d)
        self.cond_type = nn.Parameter(torch.zeros(NUM_COND_TOKENS, d))
        self.level_embed = nn.Embedding(len(self.lengths), d)
        layer = nn.TransformerEncoderLayer(
            d, cfg.num_heads, cfg.ffn_dim, cfg.dropout, activation="gelu", batch_first=True, norm_first=True
        )
        # pre-norm (with a final norm) rather than the authors' post-norm BERT: the cpu recipe trains every
        # method at lr 1e-3 after a 300-step warm-up, and pre-norm transformers train stably without a warm-up
        # tuned to them; the parameter count is the same but for that last norm
        self.refiner = nn.TransformerEncoder(
            layer, cfg.num_layers, norm=nn.LayerNorm(d), enable_nested_tensor=False
        )
        self.action_proj = nn.Linear(d, action_dim)
        nn.init.normal_(self.cond_type, std=0.02)
        nn.init.normal_(self.level_embed.weight, std=0.02)
        padded = self.lengths[-1]
        for i, n in enumerate(self.lengths):
            self.register_buffer(f"_time{i}", time_codes(n, padded, d), persistent=False)

    def expand(self, cond: torch.Tensor, state: torch.Tensor) -> list[torch.Tensor]:
        """Every level's refined latents: [(B, 1, D), (B, 2, D), ..., (B, P, D)]."""
        tokens = (
            torch.stack([self.obs_proj(cond), self.state_proj(state)], dim=1) + self.cond_type
        )  # (B, 2, D)
        x = cond.new_zeros(cond.shape[0], 1, tokens.shape[-1])  # (B, 1, D)
        levels = []
        for i, n in enumerate(self.lengths):
            if i:
                x = upsample2x(x)  # (B, n, D)
            x = x + getattr(self, f"_time{i}") + self.level_embed.weight[i]
            x = self.refiner(torch.cat([x, tokens], dim=1))[:, :n]  # (B, n + 2, D) -> (B, n, D)
            levels.append(x)
        return levels

    def forward(self, cond: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        return self.action_proj(self.expand(cond, state)[-1][:, : self.horizon])  # (B, H, Da)


class DensePolicy(ObservationPolicy):
    """The dense kinds (dense2d, dense3d): the variant's encoder (ObservationPolicy) + DenseHead."""

    def __init__(self, cfg: PolicyConfig, reconstructor: nn.Module | None = None) -> None:
        super().__init__(cfg, reconstructor)
        self.head = DenseHead(self.encoder.out_dim, cfg.action_dim, cfg.action_dim, cfg.horizon, cfg.dense)

    def _masked_state(self, obs: dict, generator: torch.Generator | None) -> torch.Tensor:
        """The normalised state (B, To, A*8) with a DenseConfig.state_mask_ratio share of entries zeroed."""
        state = self._state(obs)
        ratio = self.cfg.dense.state_mask_ratio
        if ratio == 0:
            return state
        gdev = generator.device if generator is not None else state.device
        keep = torch.rand(state.shape, generator=generator, device=gdev).to(state.device) >= ratio
        return state * keep

    def _window(self, obs: dict, generator: torch.Generator | None) -> torch.Tensor:
        """Normalised action window (B, H, A*8). In training, dropout draws from a seed taken from
        `generator` (the global RNG restored after), so a resumed run repeats the uninterrupted one."""
        self.check_fitted()
        state = self._masked_state(obs, generator)
        cond = self.encode(obs, state=state)  # (B, G)
        if not (self.training and generator is not None):
            return self.head(cond, state[:, -1])
        seed = int(torch.randint(0, 2**62, (1,), generator=generator))
        devices = [cond.device] if cond.device.type == "cuda" else []
        with torch.random.fork_rng(devices=devices):
            torch.manual_seed(seed)
            return self.head(cond, state[:, -1])

    def compute_loss(self, batch: dict, generator: torch.Generator | None = None):
        """MSE between the expanded window and the normalised actions (B, H, A*8) -> (scalar loss, metrics)."""
        target = self.action_target(batch)
        loss = F.mse_loss(self._window(batch, generator), target)
        return loss, {"loss": loss.detach()}

    @torch.no_grad()
    def predict_window(self, obs, generator=None, noise=None, num_inference_steps=None, sampler=None):
        """The whole window (B, H, A*8), un-normalised: one expansion, no sampling loop."""
        for name, value in (("noise", noise), ("inference_steps", num_inference_steps), ("sampler", sampler)):
            if value is not None:
                raise BadInputError(
                    f"{self.cfg.kind} expands its actions in one pass: it takes no {name.replace('_', ' ')}",
                    field=name,
                )
        return self.normalizer.unnormalize("action", self._window(obs, generator))

"""NoPoSplat-style pose-free reconstructor: shared ViT encoder, cross-view decoder, per-pixel Gaussian head.

Why this shape: the encoder is shared by all views and sees the intrinsics
as one extra token (scale cue); the decoder is asymmetric (view 0 has its own weights, the other views
share a second set) and every block cross-attends to the concatenated tokens of all *other* views,
which is how view 0 becomes the canonical frame. Position enters as 2-D RoPE (base 100).

View 0's Gaussians sit on its pixel rays by construction: means = K^-1 [u + 0.5, v + 0.5, 1] * depth,
so a Gaussian predicted for pixel (u, v) projects back exactly onto (u, v). The other views either
predict a relative pose cam0_from_camv plus per-pixel depth ("pose_depth") or a free point map in
view 0's frame ("xyz", NoPoSplat's expm1 parameterisation). Only RGB and intrinsics go in.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gaudp.choices import TRUNK_DTYPE_CHOICES
from gaudp.errors import BadInputError
from gaudp.recon.config import ReconConfig
from gaudp.types import Gaussians, rotmat_to_quat

# raw channels of the Gaussian head after the position channels
_N_OPA, _N_SCALE, _N_ROT, _N_RGB = 1, 3, 4, 3
_N_PARAM = _N_OPA + _N_SCALE + _N_ROT + _N_RGB


TRUNK_DTYPES = {name: getattr(torch, name) for name in TRUNK_DTYPE_CHOICES if name != "auto"}


def trunk_dtype_name(dtype: torch.dtype) -> str:
    """torch.bfloat16 -> "bfloat16": the --recon-dtype spelling, for logs and eval identities."""
    return str(dtype).removeprefix("torch.")


def native_bf16(device: str | torch.device) -> bool:
    """Whether bfloat16 matmuls run natively here (CUDA with bf16, or a CPU with AVX512-BF16 / AMX via
    oneDNN); elsewhere they are emulated and slower than float32."""
    dev = torch.device(device)
    if dev.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if dev.type == "cpu":
        return torch.backends.mkldnn.is_available() and bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    return False


def resolve_trunk_dtype(name: str, device: str | torch.device) -> torch.dtype:
    """recon_dtype: "auto" is bfloat16 where it is native (see native_bf16), float32 otherwise."""
    if name == "auto":
        return torch.bfloat16 if native_bf16(device) else torch.float32
    if name not in TRUNK_DTYPES:
        raise BadInputError(
            f"expected one of {', '.join(TRUNK_DTYPE_CHOICES)}, got {name!r}", field="recon_dtype"
        )
    return TRUNK_DTYPES[name]


# --------------------------------------------------------------------------------------------------
# 2-D rotary position embedding
# --------------------------------------------------------------------------------------------------


def rope_tables(positions: Tensor, head_dim: int, base: float) -> tuple[Tensor, Tensor]:
    """cos and signed sin tables (L, head_dim) for integer (row, col) positions (L, 2): half the dims per
    axis. The sin table carries rotate-half's sign, so `apply_rope` is two products and one swap."""
    half = head_dim // 2
    inv = base ** (-torch.arange(0, half, 2, dtype=torch.float32) / half)  # (half/2,)
    parts_cos, parts_sin = [], []
    for axis in range(2):
        ang = positions[:, axis : axis + 1].float() * inv[None]  # (L, half/2)
        parts_cos.append(torch.cat([ang, ang], dim=-1).cos())
        parts_sin.append(torch.cat([-ang.sin(), ang.sin()], dim=-1))
    return torch.cat(parts_cos, -1), torch.cat(parts_sin, -1)


def apply_rope(x: Tensor, cos: Tensor, sin_signed: Tensor) -> Tensor:
    """x (N, heads, L, d), d split into a row half and a column half, each rotated on its own (RoPE-2D).

    Per half [a, b]: [a, b] * cos + [-b, a] * sin, computed as [b, a] * (sign-folded sin): the same
    products and sums as the rotate-half form, without its chunk / negate / cat copies. The swap is a
    stack of two views (one copy); `flip` on these strided tensors took ~10 % longer per call.
    """
    q = x.shape[-1] // 4
    pairs = x.unflatten(-1, (2, 2, q))
    swapped = torch.stack([pairs[..., 1, :], pairs[..., 0, :]], dim=-2).flatten(-3)
    return torch.addcmul(x * cos, swapped, sin_signed)


# --------------------------------------------------------------------------------------------------
# Transformer blocks (pre-norm, CroCo-style)
# --------------------------------------------------------------------------------------------------


class Attention(nn.Module):
    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(
        self, x: Tensor, y: Tensor, rope_q: tuple[Tensor, Tensor], rope_k: tuple[Tensor, Tensor]
    ) -> Tensor:
        """x (N, Lq, D) attends to y (N, Lk, D); rope tables (Lq, d) and (Lk, d)."""
        n, lq, d = x.shape
        h = self.heads
        q = self.q(x).reshape(n, lq, h, d // h).transpose(1, 2)
        k, v = self.kv(y).reshape(n, y.shape[1], 2, h, d // h).permute(2, 0, 3, 1, 4)
        q = apply_rope(q, *rope_q)
        k = apply_rope(k, *rope_k)
        out = F.scaled_dot_product_attention(q, k, v)
        return self.proj(out.transpose(1, 2).reshape(n, lq, d))


def _mlp(dim: int, ratio: float) -> nn.Sequential:
    hidden = int(dim * ratio)
    return nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))


class EncoderBlock(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.norm1, self.attn = nn.LayerNorm(dim), Attention(dim, heads)
        self.norm2, self.mlp = nn.LayerNorm(dim), _mlp(dim, mlp_ratio)

    def forward(self, x: Tensor, rope: tuple[Tensor, Tensor]) -> Tensor:
        h = self.norm1(x)
        x = x + self.attn(h, h, rope, rope)
        return x + self.mlp(self.norm2(x))


class DecoderBlock(nn.Module):
    """Self-attention, cross-attention to the other views' tokens, MLP (CroCo DecoderBlock)."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.norm1, self.self_attn = nn.LayerNorm(dim), Attention(dim, heads)
        self.norm2, self.norm_y, self.cross_attn = nn.LayerNorm(dim), nn.LayerNorm(dim), Attention(dim, heads)
        self.norm3, self.mlp = nn.LayerNorm(dim), _mlp(dim, mlp_ratio)

    def forward(
        self, x: Tensor, y: Tensor, rope_x: tuple[Tensor, Tensor], rope_y: tuple[Tensor, Tensor]
    ) -> Tensor:
        h = self.norm1(x)
        x = x + self.self_attn(h, h, rope_x, rope_x)
        x = x + self.cross_attn(self.norm2(x), self.norm_y(y), rope_x, rope_y)
        return x + self.mlp(self.norm3(x))


# --------------------------------------------------------------------------------------------------
# Gaussian head: token features -> full-resolution raw parameters, with NoPoSplat's RGB feature skip
# --------------------------------------------------------------------------------------------------


class GaussianHead(nn.Module):
    """Tokens (N, h*w, C_in) + image (N, 3, H, W) -> raw maps (N, out_ch, H, W).

    A per-token linear map unfolds each token into its p x p pixels (pixel shuffle) on top of a bilinear
    upsampling of a per-token feature (smooth across patch seams, the job DPT's fusion blocks do), the
    image skip feature ReLU(Conv7x7(rgb)) is added at full resolution, and two 3x3 convs refine.
    """

    def __init__(self, in_dim: int, channels: int, patch: int, out_ch: int, grid: tuple[int, int]) -> None:
        super().__init__()
        self.grid, self.patch = grid, patch
        self.norm = nn.LayerNorm(in_dim)
        self.proj = nn.Linear(in_dim, channels * patch * patch)
        self.coarse = nn.Linear(in_dim, channels)
        self.skip = nn.Conv2d(3, channels, 7, padding=3)
        self.refine = nn.Sequential(
            nn.Conv2d(channels, channels, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(channels, channels, 3, padding=1),
            nn.ReLU(),
        )
        self.out = nn.Conv2d(channels, out_ch, 1)
        nn.init.normal_(self.out.weight, std=1e-3)
        nn.init.zeros_(self.out.bias)

    def forward(self, tokens: Tensor, image: Tensor) -> Tensor:
        n = tokens.shape[0]
        gh, gw = self.grid
        t = self.norm(tokens)
        f = F.pixel_shuffle(self.proj(t).reshape(n, gh, gw, -1).permute(0, 3, 1, 2), self.patch)
        c = self.coarse(t).reshape(n, gh, gw, -1).permute(0, 3, 1, 2)
        f = f + F.interpolate(c, scale_factor=self.patch, mode="bilinear", align_corners=False)
        f = F.relu(f + F.relu(self.skip(image)))
        return self.out(self.refine(f))


class PoseHead(nn.Module):
    """Pooled decoder tokens of view v (N, D) -> cam0_from_camv (N, 4, 4); starts at the identity."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.mlp = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, 9))
        nn.init.zeros_(self.mlp[-1].weight)
        nn.init.zeros_(self.mlp[-1].bias)

    def forward(self, pooled: Tensor) -> Tensor:
        r = self.mlp(pooled)
        eye = torch.eye(3, dtype=r.dtype, device=r.device)
        R = rot6d_to_matrix(r[:, :3] + eye[0], r[:, 3:6] + eye[1])
        T = torch.eye(4, dtype=r.dtype, device=r.device).repeat(r.shape[0], 1, 1)
        T[:, :3, :3] = R
        T[:, :3, 3] = r[:, 6:9]
        return T


def rot6d_to_matrix(a1: Tensor, a2: Tensor) -> Tensor:
    """Gram-Schmidt of two 3-vectors (N, 3) -> rotation (N, 3, 3) with them as first columns."""
    b1 = F.normalize(a1, dim=-1)
    b2 = F.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def quat_mul(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product of wxyz quaternions (..., 4)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def pixel_rays(K: Tensor, height: int, width: int) -> Tensor:
    """Rays with z = 1 through pixel centres: K (..., 3, 3) -> (..., H, W, 3)."""
    v, u = torch.meshgrid(
        torch.arange(height, dtype=K.dtype, device=K.device) + 0.5,
        torch.arange(width, dtype=K.dtype, device=K.device) + 0.5,
        indexing="ij",
    )
    pix = torch.stack([u, v, torch.ones_like(u)], dim=-1)  # (H, W, 3)
    Kinv = torch.linalg.inv(K)
    return torch.einsum("...ij,hwj->...hwi", Kinv, pix)


def normalize_intrinsics(K: Tensor, height: int, width: int) -> Tensor:
    """Pixel K -> NoPoSplat's image-size-normalised K (row 0 / W, row 1 / H)."""
    scale = torch.tensor([width, height, 1.0], dtype=K.dtype, device=K.device)
    return K / scale[:, None]


# --------------------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------------------


class ReconModel(nn.Module):
    """images (B, V, 3, H, W) in [0, 1] + pixel intrinsics K (B, V, 3, 3) -> pixel-aligned Gaussians."""

    kind = "gaudp.recon.noposplat"

    def __init__(self, cfg: ReconConfig) -> None:
        super().__init__()
        self.cfg = cfg
        p, (gh, gw) = cfg.patch_size, cfg.grid
        self.patch_embed = nn.Conv2d(3, cfg.enc_dim, p, stride=p)
        self.intrinsics_embed = nn.Linear(9, cfg.enc_dim)
        self.enc_blocks = nn.ModuleList(
            [EncoderBlock(cfg.enc_dim, cfg.enc_heads, cfg.mlp_ratio) for _ in range(cfg.enc_depth)]
        )
        self.enc_norm = nn.LayerNorm(cfg.enc_dim)
        self.decoder_embed = nn.Linear(cfg.enc_dim, cfg.dec_dim)
        self.dec_blocks = nn.ModuleList(
            [DecoderBlock(cfg.dec_dim, cfg.dec_heads, cfg.mlp_ratio) for _ in range(cfg.dec_depth)]
        )
        self.dec_blocks2 = nn.ModuleList(
            [DecoderBlock(cfg.dec_dim, cfg.dec_heads, cfg.mlp_ratio) for _ in range(cfg.dec_depth)]
        )
        self.dec_norm = nn.LayerNorm(cfg.dec_dim)
        # the heads read the decoder input, the middle decoder layer and the last one (DPT-lite hooks)
        self.hooks = sorted({cfg.dec_depth // 2, cfg.dec_depth})
        head_in = cfg.dec_dim * (1 + len(self.hooks))
        pos_ch_other = 1 if cfg.other_views == "pose_depth" else 3
        self.head0 = GaussianHead(head_in, cfg.head_channels, p, 1 + _N_PARAM, (gh, gw))
        self.head1 = GaussianHead(head_in, cfg.head_channels, p, pos_ch_other + _N_PARAM, (gh, gw))
        self.pose_head = PoseHead(cfg.dec_dim) if cfg.other_views == "pose_depth" else None
        self._init_head_bias(self.head0, 1)
        self._init_head_bias(self.head1, pos_ch_other)

        rows, cols = torch.meshgrid(torch.arange(gh), torch.arange(gw), indexing="ij")
        pos = torch.stack([rows.flatten(), cols.flatten()], -1)
        pos = torch.cat([pos, torch.tensor([[gh, 0]])], 0)  # intrinsics token: a fake patch below the grid
        for name, dim, heads in (("enc", cfg.enc_dim, cfg.enc_heads), ("dec", cfg.dec_dim, cfg.dec_heads)):
            cos, sin = rope_tables(pos, dim // heads, cfg.rope_base)
            self.register_buffer(f"_{name}_cos", cos, persistent=False)
            self.register_buffer(f"_{name}_sin", sin, persistent=False)
        self.trunk_dtype = torch.float32

    def set_trunk_dtype(self, dtype: torch.dtype) -> ReconModel:
        """Run the transformer blocks (encoder and decoder) in `dtype`, for inference.

        Why: the blocks are ~3/4 of a reconstruction and matmul-bound; in bfloat16 on a CPU with AMX they
        take ~28 % less time, and the Gaussians' positions move by a median 0.4-0.5 mm (p99 14-20 mm) on the
        cpu-preset scenes. Embeddings, norms, the pose and Gaussian heads stay float32, and so do the
        outputs. The blocks' weights are cast in place: do not train or save a model after this.
        """
        if dtype not in TRUNK_DTYPES.values():
            raise BadInputError(f"set_trunk_dtype: expected one of {list(TRUNK_DTYPES)}, got {dtype}")
        for blocks in (self.enc_blocks, self.dec_blocks, self.dec_blocks2):
            blocks.to(dtype)
        self.trunk_dtype = dtype
        return self

    def _rope(self, name: str) -> tuple[Tensor, Tensor]:
        cos, sin = getattr(self, f"_{name}_cos"), getattr(self, f"_{name}_sin")
        return cos.to(self.trunk_dtype), sin.to(self.trunk_dtype)

    def _init_head_bias(self, head: GaussianHead, pos_ch: int) -> None:
        """Start at init_depth (or a point init_depth ahead), opacity_init, ~scale_px pixels, identity, grey."""
        b = head.out.bias.data
        if pos_ch == 3:
            b[2] = math.log1p(self.cfg.init_depth)
        o = pos_ch
        b[o] = math.log(self.cfg.opacity_init / (1 - self.cfg.opacity_init))
        b[o + 1 : o + 4] = math.log(math.e - 1)  # softplus -> 1
        b[o + 4] = 1.0  # quaternion w

    # -- validation -------------------------------------------------------------------------------
    def check_inputs(self, images: Tensor, K: Tensor) -> None:
        cfg = self.cfg
        if not isinstance(images, Tensor) or images.dim() != 5 or images.shape[2] != 3:
            shape = tuple(images.shape) if isinstance(images, Tensor) else type(images).__name__
            raise BadInputError(f"images: expected a (B, V, 3, H, W) float tensor, got {shape}")
        if not images.is_floating_point():
            raise BadInputError(
                f"images: expected float in [0, 1], got dtype {images.dtype} (divide uint8 by 255)"
            )
        b, v, _, h, w = images.shape
        if (h, w) != (cfg.image_height, cfg.image_width):
            raise BadInputError(
                f"images: this model was built for {cfg.image_height}x{cfg.image_width} (HxW), got {h}x{w}"
            )
        if not cfg.min_views <= v <= cfg.max_views:
            raise BadInputError(f"images: this model takes {cfg.min_views}..{cfg.max_views} views, got {v}")
        if not isinstance(K, Tensor) or tuple(K.shape) != (b, v, 3, 3):
            shape = tuple(K.shape) if isinstance(K, Tensor) else type(K).__name__
            raise BadInputError(f"K: expected pixel intrinsics of shape {(b, v, 3, 3)}, got {shape}")

    # -- forward ----------------------------------------------------------------------------------
    def encode(self, images: Tensor, K: Tensor) -> Tensor:
        """(B, V, 3, H, W), (B, V, 3, 3) -> encoder tokens (B, V, L + 1, enc_dim)."""
        b, v = images.shape[:2]
        cfg = self.cfg
        x = self.patch_embed(images.flatten(0, 1) * 2 - 1).flatten(2).transpose(1, 2)  # (BV, L, D)
        kn = normalize_intrinsics(K, cfg.image_height, cfg.image_width).reshape(b * v, 1, 9)
        x = torch.cat([x, self.intrinsics_embed(kn)], dim=1).to(self.trunk_dtype)
        rope = self._rope("enc")
        for blk in self.enc_blocks:
            x = blk(x, rope)
        return self.enc_norm(x.float()).reshape(b, v, x.shape[1], -1)

    def decode(self, tokens: Tensor) -> list[Tensor]:
        """Encoder tokens (B, V, L1, enc_dim) -> hooked decoder features, each (B, V, L1, dec_dim)."""
        b, v, l1, _ = tokens.shape
        x = self.decoder_embed(tokens)
        feats = [x]
        x = x.to(self.trunk_dtype)
        rope = self._rope("dec")
        rope_mem = (rope[0].repeat(v - 1, 1), rope[1].repeat(v - 1, 1))
        others = [[u for u in range(v) if u != i] for i in range(v)]
        for i in range(self.cfg.dec_depth):
            mem = x[:, others[0]].reshape(b, (v - 1) * l1, -1)
            x0 = self.dec_blocks[i](x[:, 0], mem, rope, rope_mem)
            mem_rest = torch.stack([x[:, o].reshape(b, (v - 1) * l1, -1) for o in others[1:]], 1)
            xr = self.dec_blocks2[i](
                x[:, 1:].reshape(b * (v - 1), l1, -1),
                mem_rest.reshape(b * (v - 1), (v - 1) * l1, -1),
                rope,
                rope_mem,
            ).reshape(b, v - 1, l1, -1)
            x = torch.cat([x0[:, None], xr], dim=1)
            if i + 1 == self.cfg.dec_depth:
                x = self.dec_norm(x.float())
            if i + 1 in self.hooks:
                feats.append(x.float())
        return feats

    def features(self, images: Tensor, K: Tensor) -> tuple[Tensor, Tensor]:
        """-> head input tokens (B, V, L, C) (hooked decoder features, intrinsics token dropped) and the
        last decoder layer (B, V, L + 1, dec_dim) the pose head pools."""
        feats = self.decode(self.encode(images, K))
        return torch.cat(feats, dim=-1)[:, :, :-1], feats[-1]

    def heads(self, f: Tensor, images: Tensor) -> tuple[Tensor, Tensor]:
        """Head tokens + images -> raw maps of view 0 (B, C0, H, W) and of the others (B, V-1, C1, H, W)."""
        b, v = images.shape[:2]
        raw0 = self.head0(f[:, 0], images[:, 0])
        raw1 = self.head1(f[:, 1:].flatten(0, 1), images[:, 1:].flatten(0, 1))
        return raw0, raw1.reshape(b, v - 1, *raw1.shape[1:])

    def forward(self, images: Tensor, K: Tensor) -> Gaussians:
        """Differentiable reconstruction; see `reconstruct` for inference. Returns (B, V, H, W) Gaussians."""
        self.check_inputs(images, K)
        K = K.to(images.dtype)
        f, last = self.features(images, K)
        raw0, raw1 = self.heads(f, images)
        return self.gaussians_from_raw(images, K, raw0, raw1, last)

    def gaussians_from_raw(
        self, images: Tensor, K: Tensor, raw0: Tensor, raw1: Tensor, last: Tensor
    ) -> Gaussians:
        """Raw head maps -> Gaussians: depths along the rays, the other views' poses, activations."""
        cfg = self.cfg
        b, v, _, h, w = images.shape
        rays = pixel_rays(K, h, w)  # (B, V, H, W, 3)

        depth0 = self._depth(raw0[:, 0])
        means0 = rays[:, 0] * depth0[..., None]
        poses = torch.eye(4, dtype=images.dtype, device=images.device).repeat(b, v, 1, 1)
        if cfg.other_views == "pose_depth":
            depth1 = self._depth(raw1[:, :, 0])  # (B, V-1, H, W) along each view's own ray
            pooled = last[:, 1:].mean(dim=2).flatten(0, 1)
            T = self.pose_head(pooled).reshape(b, v - 1, 4, 4)
            poses = torch.cat([poses[:, :1], T], dim=1)
            local = rays[:, 1:] * depth1[..., None]
            means1 = torch.einsum("bvij,bvhwj->bvhwi", T[..., :3, :3], local) + T[:, :, None, None, :3, 3]
            praw1 = raw1[:, :, 1:]
        else:
            r = raw1[:, :, :3].permute(0, 1, 3, 4, 2)
            nrm = r.norm(dim=-1, keepdim=True).clamp_min(1e-8)
            means1 = r / nrm * torch.expm1(nrm)
            depth1 = means1[..., 2]
            praw1 = raw1[:, :, 3:]
        depth = torch.cat([depth0[:, None], depth1], dim=1)
        means = torch.cat([means0[:, None], means1], dim=1)
        praw = (
            torch.cat([raw0[:, None, 1:], praw1], dim=1).permute(0, 1, 3, 4, 2).contiguous()
        )  # (B, V, H, W, 11)
        opa, sc, rot, rgb = praw.split([_N_OPA, _N_SCALE, _N_ROT, _N_RGB], dim=-1)
        # pixel-footprint scale: ~scale_px pixels wide at the Gaussian's own depth
        focal = 0.5 * (K[..., 0, 0] + K[..., 1, 1])[:, :, None, None, None]
        z = depth.abs().clamp_min(cfg.near)[..., None]
        scales = F.softplus(sc.contiguous()) * cfg.scale_px * z / focal  # strided softplus: ~7x slower on CPU
        uncapped = scales
        if cfg.scale_cap == "soft":
            scales = scales * cfg.max_scale / (cfg.max_scale + scales)
        scales = scales.clamp(cfg.min_scale, cfg.max_scale)
        quats = F.normalize(rot, dim=-1)
        if cfg.color_residual:
            pix = images.permute(0, 1, 3, 4, 2).clamp(0.01, 0.99)
            rgb = rgb + torch.log(pix / (1 - pix))
        if cfg.other_views == "pose_depth":
            qR = rotmat_to_quat(poses[:, :, :3, :3])[:, :, None, None]  # rotate local frames into cam0
            quats = quat_mul(qR.expand_as(quats), quats)
        return Gaussians(
            means=means,
            quats=quats,
            scales=scales,
            opacities=torch.sigmoid(opa[..., 0]),
            colors=torch.sigmoid(rgb),
            frame="cam0",
            meta={
                "cam0_from_cam": poses,
                "poses_estimated": cfg.other_views == "pose_depth",  # "xyz" predicts no pose (identity here)
                "depth": depth,
                "scales_uncapped": uncapped,
            },
        )

    def _depth(self, raw: Tensor) -> Tensor:
        """Depth along the ray in metres: near + (init - near) * exp(raw), capped at far."""
        cfg = self.cfg
        return (cfg.near + (cfg.init_depth - cfg.near) * torch.exp(raw.clamp(max=10.0))).clamp(max=cfg.far)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


@torch.inference_mode()
def reconstruct(model: ReconModel, images: Tensor, K: Tensor) -> Gaussians:
    """Pose-free inference: images (B, V, 3, H, W) in [0, 1], K (B, V, 3, 3) -> Gaussians (B, V, H, W), frame cam0.

    meta["cam0_from_cam"] (B, V, 4, 4) holds the predicted relative poses, meta["depth"] (B, V, H, W).
    """
    was_training = model.training
    model.eval()
    try:
        dev = next(model.parameters()).device
        return model(images.to(dev), K.to(dev))
    finally:
        model.train(was_training)

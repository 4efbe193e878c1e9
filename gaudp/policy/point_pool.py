"""Max over each cloud's points of a per-point network, with autograd run on the winning points only.

DP3's encoders (and 3D Dense Policy, which shares them) apply an MLP to every point and max-pool each channel
over the cloud. The max passes gradient to one point per cloud and channel, so every other point's share
of the backward is zero, yet plain autograd keeps every point's activations and multiplies dense
(points x width) matrices through every layer. At the cpu preset (96 clouds of 512 points per training step)
that backward was most of a DP3 XYZ+RGB or 3D Dense Policy step. `max_over_points` finds the winners with
one forward pass without autograd, then runs the network again with autograd on the winning points alone:
the same values and the same gradients (the winners are `torch.max`'s own, so ties resolve as it resolves
them). `max_over_points_reference` is the plain form it is tested against.

When the network ends in a bare Linear (DP3's XYZ+RGB encoder: 256 -> 512, no activation after it), half the
points of a cloud win some channel (241 of 512 at the cpu preset), and that layer is three quarters of the
network's multiply-adds, so running all of it again on the winners costs much of what the plain form does.
The last layer is then applied per channel instead: channel c's output is its own weight row dotted with the
trunk features of its own winning point, so the wide layer runs again on one point per cloud and channel, and
only the trunk runs again on the winners (benchmarks/point_pool.py: the XYZ+RGB step 1.9x the plain form's,
against 1.56x for running the whole network again on the winners).

The network must act on each point alone (Linear, LayerNorm, pointwise activations): nothing that mixes
points, such as BatchNorm, for then a point's features would depend on the others in its batch.
"""

from __future__ import annotations

import torch
from torch import nn

# clouds per chunk of the winner search: keeps the (chunk, points, width) activations small
_CHUNK = 16


def max_over_points_reference(net: nn.Module, points: torch.Tensor) -> torch.Tensor:
    """points (N, P, D) -> per-channel max over P of net(points): (N, C)."""
    return net(points).max(dim=-2).values


def _needs_grad(net: nn.Module, points: torch.Tensor) -> bool:
    return torch.is_grad_enabled() and (
        points.requires_grad or any(p.requires_grad for p in net.parameters())
    )


def max_over_points(net: nn.Module, points: torch.Tensor) -> torch.Tensor:
    """points (N, P, D) -> (N, C): `max_over_points_reference`'s values and gradients (to float rounding),
    autograd on winners only."""
    if not _needs_grad(net, points):
        return max_over_points_reference(net, points)
    n, p, d = points.shape
    with torch.no_grad():
        winner = torch.cat(
            [net(points[s : s + _CHUNK]).argmax(dim=1) for s in range(0, n, _CHUNK)]
        )  # (N, C): the winning point of each cloud and channel
    flat = winner + torch.arange(n, device=points.device).unsqueeze(1) * p  # (N, C) rows of (N*P, D)
    rows, which = torch.unique(flat, return_inverse=True)  # (M,) winning rows, (N, C) their places in rows
    winners = points.reshape(n * p, d)[rows]  # (M, D)
    trunk, head = _split_linear_head(net)
    if head is None:
        feats = net(winners)  # (M, C), autograd on the M winners only
        return feats.gather(0, which)  # (N, C): out[i, c] = feats[which[i, c], c]
    h = trunk(winners)[which]  # (N, C, D_h): the trunk features of channel c's winning point
    return torch.einsum("ncd,cd->nc", h, head.weight) + head.bias  # (N, C): head row c on its own winner


def _split_linear_head(net: nn.Module) -> tuple[nn.Module, nn.Linear | None]:
    """(trunk, last Linear) when `net` is a Sequential ending in a bare Linear with a bias, else (net, None)."""
    last = net[-1] if isinstance(net, nn.Sequential) and len(net) > 1 else None
    if isinstance(last, nn.Linear) and last.bias is not None:
        return net[:-1], last
    return net, None

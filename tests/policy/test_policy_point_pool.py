"""The point encoders' max-pool: autograd on the winning points only gives plain autograd's values and gradients."""

from __future__ import annotations

import pytest
import torch

from gaudp.policy import point_pool
from gaudp.policy.encoders import PointMLP
from gaudp.policy.point_pool import max_over_points, max_over_points_reference


def _clouds(n: int, p: int, d: int, seed: int = 0) -> torch.Tensor:
    """A table-top-like cloud: points on a few planes and blobs, colours per blob (not uniform noise)."""
    g = torch.Generator().manual_seed(seed)
    centres = torch.rand(n, 4, d, generator=g)
    pick = torch.randint(0, 4, (n, p), generator=g)
    return torch.gather(centres, 1, pick.unsqueeze(-1).expand(-1, -1, d)) + 0.05 * torch.randn(
        n, p, d, generator=g
    )


def _grads(net: PointMLP, points: torch.Tensor, pool) -> list[torch.Tensor]:
    net.zero_grad()
    pts = points.clone().requires_grad_()
    out = net.proj(pool(net.mlp, pts))
    (out * torch.linspace(-1.0, 1.0, out.shape[-1])).sum().backward()
    return [out.detach(), pts.grad, *(q.grad.clone() for q in net.parameters())]


@pytest.mark.parametrize("in_dim", [3, 6])
def test_winners_only_autograd_matches_plain_autograd(in_dim, monkeypatch):
    monkeypatch.setattr(point_pool, "_CHUNK", 5)  # chunks that do not divide the clouds
    torch.manual_seed(0)
    net = PointMLP(in_dim, 64)
    points = _clouds(12, 200, in_dim)
    ref, new = _grads(net, points, max_over_points_reference), _grads(net, points, max_over_points)
    names = ["output", "points", *(n for n, _ in net.named_parameters())]
    for name, a, b in zip(names, ref, new, strict=True):
        assert a.shape == b.shape, name
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-6 * a.abs().max().item()), name
    # the reason it is faster: far fewer points than the cloud's reach the backward
    with torch.no_grad():
        winners = net.mlp(points).argmax(dim=1)
    assert max(torch.unique(w).numel() for w in winners) < points.shape[1]


def test_tied_points_route_the_gradient_as_torch_max_does():
    """A cloud of repeated points ties every channel: torch.max gives the first copy all the gradient."""
    torch.manual_seed(1)
    net = PointMLP(6, 32)
    points = _clouds(3, 10, 6).repeat(1, 3, 1)  # points 10-29 repeat points 0-9
    ref, new = _grads(net, points, max_over_points_reference), _grads(net, points, max_over_points)
    assert ref[1][:, 10:].abs().max() == 0  # the copies get nothing in plain autograd
    assert new[1][:, 10:].abs().max() == 0
    assert torch.allclose(ref[1], new[1], rtol=1e-4, atol=1e-7)


def test_without_autograd_the_pool_is_the_plain_max_and_leading_dims_pass_through():
    torch.manual_seed(2)
    net = PointMLP(6, 16)
    points = _clouds(6, 50, 6).unflatten(0, (2, 3))  # (B, To, P, 6)
    with torch.no_grad():
        out = net(points)
        assert torch.equal(max_over_points(net.mlp, points[0]), max_over_points_reference(net.mlp, points[0]))
        assert torch.allclose(out[1, 2], net(points[1, 2:3])[0], atol=1e-6)  # one cloud alone: same features
    assert out.shape == (2, 3, 16)


def test_a_bare_linear_head_never_runs_under_autograd():
    """XYZ+RGB's 512-wide last Linear is applied per channel to its winner: the layer itself runs only in the
    winner search (no autograd), while the trunk before it runs under autograd on the winners alone."""
    torch.manual_seed(3)
    net = PointMLP(6, 16)
    head, trunk_first = net.mlp[-1], net.mlp[0]
    assert isinstance(head, torch.nn.Linear)
    seen: dict[str, list[tuple[bool, int]]] = {"head": [], "trunk": []}
    head.register_forward_hook(lambda m, i, o: seen["head"].append((torch.is_grad_enabled(), i[0].shape[0])))
    trunk_first.register_forward_hook(
        lambda m, i, o: seen["trunk"].append((torch.is_grad_enabled(), i[0].numel() // i[0].shape[-1]))
    )
    points = _clouds(4, 300, 6)
    max_over_points(net.mlp, points)
    assert seen["head"] and not any(grad for grad, _ in seen["head"])
    grad_rows = [rows for grad, rows in seen["trunk"] if grad]
    assert len(grad_rows) == 1 and grad_rows[0] < 4 * 300  # the winners, fewer than every point

"""Policy models: parameter counts, every variant learns, determinism, action slice, no batch mutation."""

from __future__ import annotations

import pytest
import torch

from gaudp.errors import BadInputError
from gaudp.policy import ABLATIONS, GRIDS, build_policy, count_parameters, get_variant, make_policy_config
from gaudp.policy.config import GAUSSIAN_CHANNELS
from gaudp.policy.unet1d import ConditionalUnet1D
from tests.helpers.policy import make_batch, tiny_reconstructor

VARIANTS = [(kind, abl) for kind, abls in ABLATIONS.items() for abl in abls]
# over 5 s each to overfit on the 2-core CPU machine (the slow tier runs them): every GauDP variant, DP local
SLOW_TO_OVERFIT = {(k, a) for k, a in VARIANTS if k == "gaudp"} | {("dp", "local")}


def _policy(kind: str, abl: str, arms: int = 2, preset: str = "tiny"):
    cfg = make_policy_config(kind, preset, arms, abl)
    return build_policy(cfg, tiny_reconstructor() if kind == "gaudp" else None), cfg


@pytest.mark.parametrize("arms,expected", [(2, 130_087_440), (3, 163_642_456), (4, 197_197_472)])
def test_paper_parameter_counts(arms, expected):
    paper = {2: 129.9e6, 3: 163.6e6, 4: 197.1e6}[arms]
    with torch.device("meta"):
        dp, _ = _policy("dp", "none", arms, "paper")
        gaudp = build_policy(make_policy_config("gaudp", "paper", arms))
    n_dp, n_g = count_parameters(dp), count_parameters(gaudp)
    assert n_dp == expected
    assert abs(n_dp - paper) / paper < 0.005
    assert (
        5_000 < n_g - n_dp < 15_000
    )  # the prefuse conv only (paper: ~10k); the reconstructor is not counted


def test_unet_parameter_formula():
    # the UNet parameter count: 62,977,408 + 14,336 G + 1,793 Da at 256/512/1024, step embed 128.
    cfg = make_policy_config("dp", "paper").unet
    with torch.device("meta"):
        unet = ConditionalUnet1D(16, 3120, cfg)
    assert sum(p.numel() for p in unet.parameters()) == 62_977_408 + 14_336 * 3120 + 1_793 * 16


@pytest.mark.parametrize("batch", [1, 3])
@pytest.mark.parametrize(
    "c_in,c_out,kernel,stride,pad", [(24, 40, 5, 1, 2), (40, 40, 3, 2, 1), (40, 16, 1, 1, 0)]
)
def test_inference_conv1d_matches_torch(batch, c_in, c_out, kernel, stride, pad):
    """Without autograd the UNet's Conv1d is an im2col matmul; it must give torch's convolution."""
    from gaudp.policy.unet1d import Conv1d

    torch.manual_seed(0)
    conv = Conv1d(c_in, c_out, kernel, stride, pad)
    x = torch.randn(batch, c_in, 8)
    want = torch.nn.functional.conv1d(x, conv.weight, conv.bias, stride, pad)
    with torch.no_grad():
        got = conv(x)
    assert got.shape == want.shape
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    assert torch.equal(conv(x), want)  # with autograd it is torch's convolution itself


def test_unet_film_cache_matches_the_fused_conditioning():
    """Sampling's passes take each FiLM layer's global part from a cache; the output is the fused one's."""
    torch.manual_seed(0)
    cfg = make_policy_config("dp", "tiny").unet
    unet = ConditionalUnet1D(16, 40, cfg)
    x, g = torch.randn(3, 8, 16), torch.randn(3, 40)
    t = torch.tensor([0, 7, 99])
    want = unet(x, t, g)
    cache = unet.film_cache(g)
    torch.testing.assert_close(unet(x, t, film_cache=cache), want, rtol=1e-5, atol=1e-5)
    with torch.no_grad():  # sampling's path: the cache and the im2col convolutions together
        torch.testing.assert_close(unet(x, t, film_cache=unet.film_cache(g)), want, rtol=1e-5, atol=1e-5)
    with pytest.raises(BadInputError, match="global_cond"):
        unet(x, t)
    other = unet.film_cache(torch.randn(3, 40))
    assert not torch.allclose(
        unet(x, t, film_cache=other), want, atol=1e-3
    )  # the cache carries the condition


@pytest.mark.parametrize(
    "kind,abl",
    [
        pytest.param(k, a, marks=pytest.mark.slow) if (k, a) in SLOW_TO_OVERFIT else (k, a)
        for k, a in VARIANTS
    ],
)
def test_every_variant_overfits_one_batch(kind, abl):
    torch.manual_seed(0)
    policy, cfg = _policy(kind, abl)
    batch = make_batch(cfg, 4, depth=cfg.uses_points)
    policy.fit_normalizer([batch])
    opt = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=2e-3)
    losses = []
    for i in range(30):
        loss, _ = policy.compute_loss(batch, torch.Generator().manual_seed(i % 3))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert sum(losses[-3:]) < 0.8 * sum(losses[:3]), losses
    if kind == "gaudp":
        assert all(not p.requires_grad for p in policy.reconstructor.parameters())


@pytest.mark.parametrize("kind", ["dp", "gaudp", "dp3"])
def test_predict_chunk_deterministic_and_sliced(kind):
    policy, cfg = _policy(kind, "none")
    batch = make_batch(cfg, 2, depth=kind == "dp3")
    policy.fit_normalizer([batch])
    a = policy.predict_chunk(batch, torch.Generator().manual_seed(3))
    b = policy.predict_chunk(batch, torch.Generator().manual_seed(3))
    c = policy.predict_chunk(batch, torch.Generator().manual_seed(4))
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert a.shape == (2, 6, cfg.action_dim)
    window = policy.predict_window(batch, torch.Generator().manual_seed(3))
    assert window.shape == (2, 8, cfg.action_dim)
    assert torch.allclose(window[:, 2:8], a)  # To 3, H 8 -> 6 actions starting at index 2


def test_action_slice_config():
    cfg = make_policy_config("dp", "paper")
    assert (cfg.n_obs_steps, cfg.horizon, cfg.n_action_steps, cfg.action_start) == (3, 8, 6, 2)
    with pytest.raises(BadInputError, match="n_action_steps"):
        make_policy_config("dp", "paper", n_action_steps=7)


def test_ddim_option_and_clip_range():
    policy, cfg = _policy("dp", "none")
    batch = make_batch(cfg, 2)
    policy.fit_normalizer([batch])
    a = policy.predict_window(batch, torch.Generator().manual_seed(0), sampler="ddim", num_inference_steps=5)
    lo, hi = policy.normalizer.stats("action")["min"], policy.normalizer.stats("action")["max"]
    assert (a >= lo - 1e-4).all() and (a <= hi + 1e-4).all()  # clip_sample keeps samples in range


@pytest.mark.parametrize(
    "kind,abl", [("dp", "none"), ("gaudp", "none"), ("gaudp", "local"), ("dp3", "xyzrgb")]
)
def test_forward_does_not_mutate_batch(kind, abl):
    policy, cfg = _policy(kind, abl)
    batch = make_batch(cfg, 2, depth=kind == "dp3")
    policy.fit_normalizer([batch])
    before = {k: v.clone() for k, v in batch.items()}
    loss, _ = policy(batch, torch.Generator().manual_seed(0))
    loss.backward()
    policy.predict_chunk(batch, torch.Generator().manual_seed(0))
    assert set(batch) == set(before)
    assert all(torch.equal(batch[k], before[k]) for k in before)


def test_select_action_queues():
    policy, cfg = _policy("dp", "none")
    batch = make_batch(cfg, 1)
    policy.fit_normalizer([batch])
    step_obs = {k: v[:, 0] for k, v in batch.items() if k != "action"}
    g = torch.Generator().manual_seed(0)
    actions = [policy.select_action(step_obs, g) for _ in range(7)]
    assert all(a.shape == (1, cfg.action_dim) for a in actions)
    # 6 actions come from one chunk, the 7th triggers a new prediction
    policy.reset()
    first = policy.select_action(step_obs, torch.Generator().manual_seed(0))
    assert torch.equal(first, actions[0])
    assert len(policy._action_queue) == cfg.n_action_steps - 1


def test_select_action_reads_only_the_steps_it_predicts_from():
    """To 3, Ta 6: chunks are predicted at steps 0, 6, 12 from the three latest observations, so steps 1-3
    and 7-9 need none. Feeding None there gives the actions that distinct real observations give."""
    policy, cfg = _policy("dp", "none")
    assert (cfg.n_obs_steps, cfg.n_action_steps) == (3, 6)
    batch = make_batch(cfg, 1)
    policy.fit_normalizer([batch])
    g = torch.Generator().manual_seed(1)
    frames = [  # a different observation at every step: reading the wrong one changes the actions
        {k: torch.rand(v[:, 0].shape, generator=g) for k, v in batch.items() if k != "action"}
        for _ in range(13)
    ]
    policy.reset()
    full = [policy.select_action(o, torch.Generator().manual_seed(0)) for o in frames]
    policy.reset()
    needed, skipped = [], []
    for o in frames:
        needed.append(policy.observation_needed())
        skipped.append(policy.select_action(o if needed[-1] else None, torch.Generator().manual_seed(0)))
    assert [t for t, n in enumerate(needed) if n] == [0, 4, 5, 6, 10, 11, 12]
    assert all(torch.equal(a, b) for a, b in zip(full, skipped, strict=True))
    policy.reset()
    for o in frames[:4]:
        policy.select_action(o)
    assert policy.observation_needed()
    with pytest.raises(BadInputError, match="enters the next prediction"):
        policy.select_action(None)


def test_bad_inputs_name_the_key():
    policy, cfg = _policy("dp", "none")
    batch = make_batch(cfg, 2)
    with pytest.raises(BadInputError, match="not fitted"):
        policy.compute_loss(batch)
    policy.fit_normalizer([batch])
    bad = dict(batch, rgb=batch["rgb"][..., :16])
    with pytest.raises(BadInputError, match="rgb"):
        policy.compute_loss(bad)
    gaudp, _ = _policy("gaudp", "none")
    gaudp.set_reconstructor(None)
    with pytest.raises(BadInputError, match="reconstructor"):
        gaudp.fit_normalizer([batch])


# -- what each ablation means (gaudp.variants), pinned by behaviour ------------------------------------


def _fitted(kind: str, abl: str, seed: int = 0):
    torch.manual_seed(seed)
    policy, cfg = _policy(kind, abl)
    batch = make_batch(cfg, 2)
    policy.fit_normalizer([batch])
    return policy.eval(), cfg, batch


def test_no_image_ignores_rgb_when_the_grids_are_fixed():
    policy, _, batch = _fitted("gaudp", "no_image")
    with_grids = {**batch, GRIDS: policy.raw_grids(batch)}
    other_rgb = {**with_grids, "rgb": torch.rand_like(batch["rgb"])}
    a = policy.predict_chunk(with_grids, torch.Generator().manual_seed(1))
    b = policy.predict_chunk(other_rgb, torch.Generator().manual_seed(1))
    assert torch.equal(a, b)
    # the image is an input of the prefused default: the same RGB change moves its actions
    gaudp, _, _ = _fitted("gaudp", "none")
    grids = {**batch, GRIDS: gaudp.raw_grids(batch)}
    moved = {**grids, "rgb": other_rgb["rgb"]}
    g = torch.Generator
    assert not torch.equal(
        gaudp.predict_chunk(grids, g().manual_seed(1)), gaudp.predict_chunk(moved, g().manual_seed(1))
    )


def test_no_gaussian_never_calls_the_reconstructor():
    policy, cfg, batch = _fitted("gaudp", "no_gaussian")
    recon = tiny_reconstructor()
    calls = []
    recon.register_forward_hook(lambda *_: calls.append(1))
    policy.set_reconstructor(recon)
    policy.predict_chunk(batch, torch.Generator().manual_seed(0))
    policy.compute_loss(batch, torch.Generator().manual_seed(0))
    assert calls == [] and cfg.variant.extra_keys == ()
    gaudp, _, _ = _fitted("gaudp", "none")
    gaudp.set_reconstructor(recon)
    gaudp.predict_chunk(batch, torch.Generator().manual_seed(0))
    assert len(calls) == 1  # the default does call it (one batched call for every To frame)


def test_no_prefuse_encodes_the_grid_with_its_own_backbone():
    policy, cfg, batch = _fitted("gaudp", "no_prefuse")
    enc = policy.encoder
    assert not hasattr(enc, "prefuse") and len(enc.grid_backbones) == cfg.num_arms
    seen = []
    enc.grid_backbones[0].stem[0].register_forward_hook(lambda m, inp, out: seen.append(inp[0].shape[1]))
    hooks = []
    enc.backbones[0].stem[0].register_forward_hook(lambda m, inp, out: hooks.append(inp[0].shape[1]))
    policy.predict_chunk(batch, torch.Generator().manual_seed(0))
    assert seen == [GAUSSIAN_CHANNELS] and hooks == [3]  # grid -> its own ResNet; image -> DP's ResNet


# what each variant builds, as the paper and the baselines' papers describe them: (how its encoder meets
# image and grid, or "points" for a point-cloud encoder; it calls the reconstructor; it reads the images;
# its clouds carry colour; one policy per arm)
BUILT = {
    ("dp", "none"): ("image", False, True, False, False),
    ("dp", "local"): ("image", False, True, False, True),
    ("dp", "large"): ("image", False, True, False, False),
    ("gaudp", "none"): ("prefuse", True, True, False, False),
    ("gaudp", "unify_coords"): ("prefuse", True, True, False, False),
    ("gaudp", "no_prefuse"): ("separate", True, True, False, False),
    ("gaudp", "no_image"): ("grid_only", True, False, False, False),
    ("gaudp", "no_gaussian"): ("image", False, True, False, False),
    ("gaudp", "local"): ("prefuse", True, True, False, True),
    ("dp3", "none"): ("points", False, False, False, False),
    ("dp3", "xyzrgb"): ("points", False, False, True, False),
    ("dense2d", "none"): ("image", False, True, False, False),
    ("dense3d", "none"): ("points", False, False, True, False),
}


def test_every_variant_builds_what_its_method_is():
    assert sorted(BUILT) == sorted(VARIANTS)  # a new variant gets its row here
    for (kind, abl), (mode, gaussians, image, colour, local) in BUILT.items():
        cfg = make_policy_config(kind, "tiny", 2, abl)
        policy = build_policy(cfg, tiny_reconstructor() if gaussians else None)
        assert hasattr(policy, "arms") == local, (kind, abl)
        enc = policy.arms[0].encoder if local else policy.encoder
        assert getattr(enc, "mode", "points") == mode, (kind, abl)
        assert (cfg.uses_gaussians, cfg.uses_image, cfg.points.use_color) == (gaussians, image, colour), (
            kind,
            abl,
        )
    assert get_variant("gaudp").frame == "agent" and get_variant("gaudp", "unify_coords").frame == "cam0"
    with pytest.raises(BadInputError, match="^ablation: "):
        get_variant("gaudp", "world")


def test_image_dropout_blanks_whole_views_in_training_only():
    """A blanked view reaches the encoder through its grid alone (its image can be anything), the mask comes
    from the step's generator (a resume draws the same), and outside training every image is kept."""
    import dataclasses

    torch.manual_seed(0)
    cfg = dataclasses.replace(make_policy_config("gaudp", "tiny", 2), image_dropout=0.5)
    policy = build_policy(cfg, tiny_reconstructor())
    batch = make_batch(cfg, 6)
    policy.fit_normalizer([batch])
    policy.train()
    keep = policy.image_keep(6, torch.Generator().manual_seed(5))
    assert keep.shape == (6, 2) and torch.equal(keep, policy.image_keep(6, torch.Generator().manual_seed(5)))
    assert 0 < keep.sum() < keep.numel()  # some views blanked, some kept
    with_grids = {**batch, GRIDS: policy.raw_grids(batch)}
    other = {**with_grids, "rgb": torch.rand_like(batch["rgb"])}
    blank = torch.zeros(6, 2, dtype=torch.bool)
    with torch.no_grad():
        a, b = (policy.encode(x, image_keep=blank) for x in (with_grids, other))
        assert torch.equal(a, b)  # every image blanked: only grids and state are read
        assert not torch.equal(*(policy.encode(x) for x in (with_grids, other)))
    # the loss draws its mask from the step's generator, not the global RNG: the same generator, the same loss
    losses = []
    for global_seed in (1, 2):
        torch.manual_seed(global_seed)
        losses.append(policy.compute_loss(batch, torch.Generator().manual_seed(9))[0].item())
    assert losses[0] == losses[1]
    policy.eval()
    assert policy.image_keep(6, torch.Generator().manual_seed(5)) is None


@pytest.mark.parametrize(
    "kind,abl,ok",
    [("gaudp", "none", True), ("gaudp", "local", True), ("gaudp", "no_prefuse", True)]
    + [("dp", "none", False), ("gaudp", "no_image", False), ("dp3", "none", False)],
)
def test_image_dropout_only_where_images_meet_grids(kind, abl, ok):
    import dataclasses

    cfg = make_policy_config(kind, "tiny", 2, abl)
    if ok:
        assert dataclasses.replace(cfg, image_dropout=0.3).image_dropout == 0.3
    else:
        with pytest.raises(BadInputError, match="image_dropout"):
            dataclasses.replace(cfg, image_dropout=0.3)
    with pytest.raises(BadInputError, match="image_dropout"):
        dataclasses.replace(cfg, image_dropout=1.0)

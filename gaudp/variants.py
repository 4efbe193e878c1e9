"""What every policy variant is: the one table the encoder, the policy, evaluation, the result tables and
the CLI read, so none of them compares ablation strings of its own.

A variant is a (kind, ablation) pair. Its row says which observation keys it needs besides rgb/state,
whether it encodes the RGB image, whether it calls the reconstructor, which frame each agent's
dispatched Gaussians are expressed in, how the grid meets the image, and its row name in the paper's
tables.

Dispatch frames (the paper, section 3.3 and the ablation paragraph):
- "agent": agent i gets the Gaussians from its own pixels with means and rotations in its *own* camera
  frame, using the reconstructor's estimate of view i relative to view 0 (pose-free: the simulator's
  extrinsics are never read at policy time). This is GauDP.
- "cam0": every agent's grid in the first view's frame, the paper's "w/ unify coor." ablation.

Fusions: "prefuse" (pixel-level: a small conv mixes image and grid, then the view's ResNet), "separate"
("w/o prefuse": a second ResNet per view encodes the grid, features concatenated), "grid_only"
("w/o Image": the grid alone, through a small stem), "image" (DP, no Gaussians), "points" (DP3).

Action heads: "diffusion" (a conditional 1-D UNet denoises the action window: DP, GauDP, DP3) or "dense"
(Dense Policy, Su et al. 2025: a bidirectional transformer expands the window coarse to fine, one step
to the whole horizon, with no noise; gaudp.policy.dense). The dense kinds reuse an encoder unchanged:
dense2d DP's (pair: dp), dense3d DP3's on xyz + rgb clouds (pair: dp3/xyzrgb), so each pair differs
only in its action head.
"""

from __future__ import annotations

from dataclasses import dataclass

from gaudp.errors import BadInputError
from gaudp.types import OBS_DEPTH, OBS_K, OBS_WORLD_FROM_CAM

DISPATCH_FRAMES = ("agent", "cam0")
FUSIONS = ("prefuse", "separate", "grid_only", "image", "points")
HEADS = ("diffusion", "dense")


@dataclass(frozen=True)
class Variant:
    """One row of the variant table.

    kind: dp | gaudp | dp3 | dense2d | dense3d. ablation: "none" for the method itself. label: the row
    name in the paper's tables. extra_keys: observation keys needed besides rgb and state. uses_image:
    the RGB image is encoded. uses_gaussians: the frozen reconstructor is called. frame: the dispatch
    frame (None without Gaussians). fusion: how image and grid meet. local: one policy per arm on its
    own view and slice. point_color: point clouds carry RGB. widened: the UNet is widened to
    GauDP-full's parameter count (gaudp.policy.params.large_unet). head: how actions are generated
    (HEADS). same_as: the variant whose network and inputs this one has, parameter for parameter (the
    paper's "w/o Gaussian" is DP): the result tables show that variant's cells in this row when it has
    none of its own. summary: one line for the CLI help.
    """

    kind: str
    ablation: str
    label: str
    extra_keys: tuple[str, ...]
    uses_image: bool
    uses_gaussians: bool
    frame: str | None
    fusion: str
    local: bool = False
    point_color: bool = False
    widened: bool = False
    head: str = "diffusion"
    same_as: str = ""
    summary: str = ""

    def __post_init__(self) -> None:
        if self.frame not in (None, *DISPATCH_FRAMES) or self.fusion not in FUSIONS or self.head not in HEADS:
            raise ValueError(
                f"Variant {self.kind}/{self.ablation}: bad frame {self.frame!r}, fusion {self.fusion!r} "
                f"or head {self.head!r}"
            )
        if self.uses_gaussians != (self.frame is not None):
            raise ValueError(f"Variant {self.kind}/{self.ablation}: a dispatch frame iff Gaussians are used")

    @property
    def name(self) -> str:
        """kind or kind/ablation, as plans, run directories and logs spell it."""
        return variant_name(self.kind, self.ablation)


def variant_name(kind: str, ablation: str = "none") -> str:
    """'gaudp', 'gaudp/unify_coords': how plans, logs and the results tables name (kind, ablation), also for
    a kind this table does not hold (the expert's evaluations)."""
    return kind if ablation in ("none", "") else f"{kind}/{ablation}"


def path_component(name: str) -> str:
    """'gaudp/unify_coords' -> 'gaudp-unify_coords': a variant name as one path component (run, result and
    export folders)."""
    return name.replace("/", "-")


_GAUDP = dict(kind="gaudp", extra_keys=(OBS_K,), uses_gaussians=True)
_DP3 = dict(
    kind="dp3",
    extra_keys=(OBS_DEPTH, OBS_K, OBS_WORLD_FROM_CAM),
    uses_image=False,
    uses_gaussians=False,
    frame=None,
    fusion="points",
)
_DENSE = dict(ablation="none", head="dense", uses_gaussians=False, frame=None)

VARIANTS: tuple[Variant, ...] = (
    Variant("dp", "none", "DP", (), True, False, None, "image", summary="one ResNet per agent camera"),
    Variant(
        "dp",
        "local",
        "Local DP",
        (),
        True,
        False,
        None,
        "image",
        local=True,
        summary="one DP per arm on its own camera and state",
    ),
    Variant(
        "dp",
        "large",
        "LargeDP",
        (),
        True,
        False,
        None,
        "image",
        widened=True,
        summary="DP with a UNet widened to GauDP-full's parameter count (policy + reconstructor)",
    ),
    Variant(
        ablation="none",
        label="GauDP",
        uses_image=True,
        frame="agent",
        fusion="prefuse",
        **_GAUDP,
        summary="each agent's Gaussians in its own camera frame, prefused with its image",
    ),
    Variant(
        ablation="unify_coords",
        label="w/ unify coor.",
        uses_image=True,
        frame="cam0",
        fusion="prefuse",
        **_GAUDP,
        summary="every agent's grid in the first view's frame",
    ),
    Variant(
        ablation="no_prefuse",
        label="w/o prefuse",
        uses_image=True,
        frame="agent",
        fusion="separate",
        **_GAUDP,
        summary="the grid through its own ResNet, features concatenated",
    ),
    Variant(
        ablation="no_image",
        label="w/o Image",
        uses_image=False,
        frame="agent",
        fusion="grid_only",
        **_GAUDP,
        summary="the Gaussian grid alone",
    ),
    Variant(
        "gaudp",
        "no_gaussian",
        "w/o Gaussian",
        (),
        True,
        False,
        None,
        "image",
        same_as="dp",
        summary="no reconstructor: DP's inputs under GauDP's name",
    ),
    Variant(
        ablation="local",
        label="Local GauDP",
        uses_image=True,
        frame="agent",
        fusion="prefuse",
        local=True,
        **_GAUDP,
        summary="one GauDP per arm; the reconstruction still sees every view",
    ),
    Variant(ablation="none", label="DP3(XYZ)", **_DP3, summary="world-frame point cloud, xyz"),
    Variant(
        ablation="xyzrgb",
        label="DP3(XYZ+RGB)",
        point_color=True,
        **_DP3,
        summary="world-frame point cloud, xyz + rgb",
    ),
    Variant(
        kind="dense2d",
        label="2D Dense Policy",
        extra_keys=(),
        uses_image=True,
        fusion="image",
        **_DENSE,
        summary="DP's per-camera ResNets; actions expanded coarse to fine by a bidirectional transformer",
    ),
    Variant(
        kind="dense3d",
        label="3D Dense Policy",
        extra_keys=_DP3["extra_keys"],
        uses_image=False,
        fusion="points",
        point_color=True,
        **_DENSE,
        summary="DP3's xyz + rgb cloud encoder (the authors' 3-D Dense Policy reads coloured clouds); "
        "actions expanded coarse to fine",
    ),
)

POLICY_KINDS: tuple[str, ...] = tuple(dict.fromkeys(v.kind for v in VARIANTS))
ABLATIONS: dict[str, tuple[str, ...]] = {
    k: tuple(v.ablation for v in VARIANTS if v.kind == k) for k in POLICY_KINDS
}
_BY_KEY = {(v.kind, v.ablation): v for v in VARIANTS}


def get_variant(kind: str, ablation: str = "none") -> Variant:
    """The variant row for (kind, ablation); a clear error naming the flag otherwise."""
    if kind not in ABLATIONS:
        raise BadInputError(f"unknown policy kind {kind!r}; valid: {', '.join(POLICY_KINDS)}", field="policy")
    try:
        return _BY_KEY[(kind, ablation)]
    except KeyError:
        raise BadInputError(
            f"{ablation!r} is not an ablation of {kind}; valid: {', '.join(ABLATIONS[kind])}",
            field="ablation",
        ) from None


def variant_named(name: str) -> Variant:
    """'gaudp/unify_coords' (kind[/ablation], as plans, run directories and logs spell it) -> its Variant."""
    kind, _, ablation = name.partition("/")
    return get_variant(kind, ablation or "none")


def ablation_help() -> str:
    """The --ablation help text, one clause per kind that has ablations."""
    named = {k: [a for a in ABLATIONS[k] if a != "none"] for k in POLICY_KINDS}
    return "; ".join(f"{k}: {' | '.join(a)}" for k, a in named.items() if a)


def variant_table_markdown() -> str:
    """The table as markdown (README and `gaudp-workbench variants`)."""
    rows = [
        "| variant | paper row | inputs | image | Gaussians (frame) | fusion | actions | what it is |",
        "|---" * 8 + "|",
    ]
    for v in VARIANTS:
        reads_rgb = v.uses_image or v.uses_gaussians or v.point_color  # the reconstructor reads RGB too
        inputs = ", ".join((*(("rgb",) if reads_rgb else ()), "state", *v.extra_keys))
        gauss = v.frame or "-"
        rows.append(
            f"| `{v.name}` | {v.label} | {inputs} | {'yes' if v.uses_image else 'no'} | {gauss} | "
            f"{v.fusion}{' (per arm)' if v.local else ''} | {v.head} | {v.summary} |"
        )
    return "\n".join(rows)

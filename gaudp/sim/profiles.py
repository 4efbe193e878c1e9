"""Render profiles: how the cameras look, never where things are. Layouts and physics do not depend on them.

`paper` is RoboFactory's data setting (320x240, `default` shader, stock Panda visuals). `fast` is for a
2-core CPU with lavapipe: 128x96, `minimal` shader and the low-poly Panda (gaudp/sim/robots.py), which is
what makes three cameras cost a few ms instead of ~300 ms.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from gaudp.errors import BadInputError

SHADERS = ("minimal", "default", "rt-fast", "rt")


@dataclass(frozen=True)
class RenderProfile:
    """Camera resolution, shader pack and robot visual model. fov stays RoboFactory's (vertical pi/2)."""

    name: str
    width: int
    height: int
    shader: str
    robot_uid: str  # "panda" (stock visuals) or "panda_lowpoly"

    def __post_init__(self) -> None:
        if self.width < 8 or self.height < 8:
            raise BadInputError(
                f"RenderProfile {self.name!r}: width/height must be >= 8, got {self.width}x{self.height}"
            )
        if self.shader not in SHADERS:
            raise BadInputError(
                f"RenderProfile {self.name!r}: shader {self.shader!r} not one of {', '.join(SHADERS)}"
            )
        if self.robot_uid not in ("panda", "panda_lowpoly"):
            raise BadInputError(f"RenderProfile {self.name!r}: robot_uid must be 'panda' or 'panda_lowpoly'")

    def with_size(self, width: int, height: int) -> RenderProfile:
        return replace(self, width=int(width), height=int(height))


PROFILES: dict[str, RenderProfile] = {
    "paper": RenderProfile("paper", 320, 240, "default", "panda"),
    "fast": RenderProfile("fast", 128, 96, "minimal", "panda_lowpoly"),
}


def get_profile(profile: str | RenderProfile) -> RenderProfile:
    """Look a profile up by name (or pass one through); unknown names list the valid ones."""
    if isinstance(profile, RenderProfile):
        return profile
    if profile not in PROFILES:
        raise BadInputError(
            f"unknown render profile {profile!r}; valid: {', '.join(PROFILES)}", field="profile"
        )
    return PROFILES[profile]

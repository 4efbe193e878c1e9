"""A low-poly Panda for CPU rendering: the stock URDF with its <visual> meshes swapped for its collision meshes.

Why: each stock visual link mesh has 7k-22k triangles and costs ~5 ms per camera frame on lavapipe; the
collision meshes (200-300 triangles) cost well under 0.1 ms. Kinematics, inertias, collision shapes and the
SRDF collision filter are copied unchanged, so physics is identical to ManiSkill's `panda`.
"""

from __future__ import annotations

import copy
import hashlib
import os
import xml.etree.ElementTree as ET
from pathlib import Path

from mani_skill import PACKAGE_ASSET_DIR
from mani_skill.agents.registration import REGISTERED_AGENTS, AgentSpec
from mani_skill.agents.robots.panda.panda import Panda

from gaudp.io import atomic_write_text

LOWPOLY_UID = "panda_lowpoly"
_SRC_DIR = Path(PACKAGE_ASSET_DIR) / "robots" / "panda"
_SRC_URDF = _SRC_DIR / "panda_v2.urdf"
_SRC_SRDF = _SRC_DIR / "panda_v2.srdf"

# Link colours: Franka's white links and dark hand, so silhouettes read like the real robot.
_LIGHT = "0.92 0.92 0.92 1"
_DARK = "0.25 0.25 0.27 1"


def cache_dir() -> Path:
    """Where generated assets live: $GAUDP_CACHE or ~/.cache/gaudp."""
    return Path(os.environ.get("GAUDP_CACHE", Path.home() / ".cache" / "gaudp")) / "sim"


def lowpoly_urdf_text(src_urdf: Path = _SRC_URDF) -> str:
    """The stock Panda URDF with every link's visuals replaced by copies of its collisions.

    Mesh paths are made absolute (pointing into the installed mani_skill assets) so the copy can live anywhere.
    """
    tree = ET.parse(src_urdf)
    root = tree.getroot()
    base = src_urdf.parent
    for elem in root.iter("mesh"):
        fn = elem.get("filename", "")
        if fn and not os.path.isabs(fn) and not fn.startswith("package://"):
            elem.set("filename", str((base / fn).resolve()))
    for link in root.findall("link"):
        collisions = link.findall("collision")
        if not collisions:
            continue
        for vis in link.findall("visual"):
            link.remove(vis)
        name = link.get("name", "")
        rgba = _DARK if ("hand" in name or "finger" in name or name.endswith("link7")) else _LIGHT
        for i, col in enumerate(collisions):
            vis = ET.Element("visual", {"name": f"{name}_lowpoly_{i}"})
            for child in col:
                vis.append(copy.deepcopy(child))
            mat = ET.SubElement(vis, "material", {"name": f"{name}_mat"})
            ET.SubElement(mat, "color", {"rgba": rgba})
            link.insert(0, vis)
    return ET.tostring(root, encoding="unicode")


def ensure_lowpoly_urdf() -> Path:
    """Write the low-poly URDF (+ the stock SRDF beside it, same stem) into the cache once; return its path.

    The file name carries a hash of the source so an upgraded mani_skill regenerates it.
    """
    text = lowpoly_urdf_text()
    digest = hashlib.sha1(text.encode()).hexdigest()[:10]
    out = cache_dir() / f"panda_lowpoly_{digest}.urdf"
    srdf = out.with_suffix(".srdf")
    if not out.exists():
        atomic_write_text(out, text)
    if not srdf.exists():
        atomic_write_text(srdf, _SRC_SRDF.read_text())
    return out


class PandaLowPoly(Panda):
    """ManiSkill's `panda` with low-poly visuals (see module docstring); same controllers and keyframes.

    Its class uid stays "panda" on purpose: ManiSkill names the multi-agent action keys and the link names
    after it, so both profiles take the same `panda-0 ... panda-{A-1}` action dict and expose the same links.
    It is registered under the robot uid "panda_lowpoly".
    """

    urdf_path = ""  # set by register_lowpoly_panda() once the cache file exists


def register_lowpoly_panda() -> str:
    """Generate the URDF and register the `panda_lowpoly` robot uid (idempotent). Returns the uid."""
    PandaLowPoly.urdf_path = str(ensure_lowpoly_urdf())
    if LOWPOLY_UID not in REGISTERED_AGENTS:
        REGISTERED_AGENTS[LOWPOLY_UID] = AgentSpec(agent_cls=PandaLowPoly, asset_download_ids=[])
    return LOWPOLY_UID

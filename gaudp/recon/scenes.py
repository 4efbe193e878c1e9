"""Procedural multi-view SAPIEN scenes for pretraining: our stand-in for NoPoSplat's RE10K pretraining.

Each scene is a table-like slab on a floor with 3-9 random primitives (boxes, spheres, capsules,
cylinders) in random colours or procedural textures (checker, stripes, noise), random ambient and
directional lighting, and a random rig of context cameras (2-4) plus held-out target cameras, all
looking at the table from robot-camera-like distances. They are deliberately *not* the task scenes.

Rendering is SAPIEN's own render camera (minimal shader; lavapipe on CPU). Generation is cached to a
small on-disk dataset of shards (`shard_XXXXX.npz`, written atomically, seeded by (seed, shard)), so a
killed generation resumes where it stopped and a re-run with the same config is a no-op.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gaudp.config import register_presets, to_dict
from gaudp.errors import BadInputError, CorruptArtifactError, MismatchError
from gaudp.io import atomic_path, atomic_write_json, package_versions

FORMAT = "gaudp-recon-scenes"
MANIFEST = "scenes.json"
GENERATOR_VERSION = 2  # bump when scene content changes, so old caches are refused rather than mixed
PRIMITIVES = ("box", "sphere", "capsule", "cylinder")
# SAPIEN tears its renderer down when the last scene dies and rebuilds it (~5-10 s on lavapipe) for the
# next one; holding the previous scene until the next exists keeps one scene ~5 ms to build and render.
_KEEPALIVE: list = []


@dataclass
class SceneConfig:
    """How scenes look and how many there are. Image size should equal the model's input size."""

    height: int = 32
    width: int = 40
    context_views: int = 3  # cameras the model sees (2..4)
    target_views: int = 2  # held-out cameras rendered only for the loss
    num_scenes: int = 16
    scenes_per_shard: int = 8
    fovy_deg: tuple[float, float] = (60.0, 95.0)
    cam_distance: tuple[float, float] = (0.55, 1.5)  # metres from the look-at point
    cam_elevation_deg: tuple[float, float] = (15.0, 65.0)
    objects: tuple[int, int] = (3, 9)
    shader: str = "minimal"

    def __post_init__(self) -> None:
        if not 2 <= self.context_views <= 4:
            raise BadInputError(f"SceneConfig.context_views={self.context_views}: expected 2..4")
        if self.target_views < 0 or self.num_scenes < 1 or self.scenes_per_shard < 1:
            raise BadInputError("SceneConfig: target_views >= 0, num_scenes >= 1, scenes_per_shard >= 1")
        if self.height < 8 or self.width < 8:
            raise BadInputError(f"SceneConfig: image size {self.height}x{self.width} too small")

    @property
    def views(self) -> int:
        return self.context_views + self.target_views

    @property
    def num_shards(self) -> int:
        return -(-self.num_scenes // self.scenes_per_shard)


register_presets(
    SceneConfig,
    {
        "tiny": SceneConfig(),
        # 4 context views so each batch can draw 2, 3 or 4 of them; ~20 ms per scene on 2 cores
        "cpu": SceneConfig(
            height=48, width=64, context_views=4, target_views=2, num_scenes=4000, scenes_per_shard=100
        ),
        "paper": SceneConfig(
            height=256, width=256, context_views=2, target_views=4, num_scenes=20000, scenes_per_shard=100
        ),
    },
)


# --------------------------------------------------------------------------------------------------
# geometry helpers
# --------------------------------------------------------------------------------------------------

# columns: the OpenCV camera axes (x right, y down, z forward) expressed in SAPIEN's camera axes
# (x forward, y left, z up)
_SAPIEN_FROM_CV = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """OpenCV world_from_cam (4, 4) for a camera at `eye` looking at `target` (any 3-sequences)."""
    eye, target = np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64)
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


def _sapien_pose(world_from_cv: np.ndarray):
    import sapien
    from scipy.spatial.transform import Rotation

    R = world_from_cv[:3, :3] @ _SAPIEN_FROM_CV.T
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return sapien.Pose(world_from_cv[:3, 3].tolist(), [w, x, y, z])


def _texture(rng: np.random.Generator) -> np.ndarray:
    """A 64x64 RGBA uint8 procedural texture: checker, stripes or smooth noise between two colours."""
    a, b = rng.uniform(0, 1, 3), rng.uniform(0, 1, 3)
    kind = rng.integers(3)
    ij = np.indices((64, 64)).astype(np.float64)
    if kind == 0:
        cell = rng.choice([4, 8, 16])
        t = (ij[0] // cell + ij[1] // cell) % 2
    elif kind == 1:
        ang, freq = rng.uniform(0, np.pi), rng.uniform(0.1, 0.5)
        t = 0.5 + 0.5 * np.sin(freq * (np.cos(ang) * ij[0] + np.sin(ang) * ij[1]))
    else:
        coarse = rng.uniform(0, 1, (8, 8))
        t = np.kron(coarse, np.ones((8, 8)))
    rgb = a[None, None] * t[..., None] + b[None, None] * (1 - t[..., None])
    rgba = np.concatenate([rgb, np.ones((64, 64, 1))], -1)
    return (rgba * 255).astype(np.uint8)


# --------------------------------------------------------------------------------------------------
# one scene
# --------------------------------------------------------------------------------------------------


def _material(rng: np.random.Generator, texture_prob: float = 0.5):
    import sapien

    mat = sapien.render.RenderMaterial(
        base_color=[*rng.uniform(0.05, 1.0, 3).tolist(), 1.0],
        roughness=float(rng.uniform(0.3, 1.0)),
        metallic=float(rng.uniform(0.0, 0.3)),
    )
    if rng.random() < texture_prob:
        mat.base_color = [1.0, 1.0, 1.0, 1.0]
        mat.base_color_texture = sapien.render.RenderTexture2D(_texture(rng), "R8G8B8A8Unorm")
    return mat


def render_device():
    """The render device `gaudp.sim.make_env` gives ManiSkill by default (render_backend "cpu"). SAPIEN
    renders on one device per process: a scene built on SAPIEN's own default device first made every
    later env in that process fail with "only supports single-GPU rendering"."""
    import sapien

    return sapien.Device("cpu")


def render_scene(cfg: SceneConfig, seed: int) -> dict[str, np.ndarray]:
    """Build and render one scene. Returns rgb (V, H, W, 3) uint8, depth (V, H, W) float32 metres
    (0 where nothing was hit), K (V, 3, 3), world_from_cam (V, 4, 4) OpenCV; context views first."""
    import sapien

    rng = np.random.default_rng(seed)
    sapien.render.set_camera_shader_dir(cfg.shader)
    scene = sapien.Scene([sapien.physx.PhysxCpuSystem(), sapien.render.RenderSystem(render_device())])
    scene.set_ambient_light(
        rng.uniform(0.15, 0.5, 3).tolist() if rng.random() < 0.3 else [rng.uniform(0.15, 0.5)] * 3
    )
    for _ in range(rng.integers(1, 3)):
        d = rng.normal(size=3)
        d[2] = -abs(d[2]) - 0.5
        scene.add_directional_light(d.tolist(), [float(rng.uniform(0.3, 1.0))] * 3)

    def static(builder, name, pose):
        a = builder.build_static(name=name)
        a.set_pose(pose)
        return a

    # a closed room (floor, four walls, ceiling) so that every camera ray hits something and every
    # pixel has a depth to supervise, then the table slab
    floor_z = -float(rng.uniform(0.4, 0.8))
    half = rng.uniform(1.5, 3.0, 2)
    top = float(rng.uniform(1.5, 2.5))
    b = scene.create_actor_builder()
    b.add_box_visual(half_size=[half[0], half[1], 0.01], material=_material(rng, 0.5))
    static(b, "floor", sapien.Pose([0, 0, floor_z - 0.01]))
    b = scene.create_actor_builder()
    b.add_box_visual(half_size=[half[0], half[1], 0.01], material=_material(rng, 0.3))
    static(b, "ceiling", sapien.Pose([0, 0, top]))
    zc, hz = (floor_z + top) / 2, (top - floor_z) / 2
    for j, (pos, hs) in enumerate(
        [
            ([half[0], 0, zc], [0.01, half[1], hz]),
            ([-half[0], 0, zc], [0.01, half[1], hz]),
            ([0, half[1], zc], [half[0], 0.01, hz]),
            ([0, -half[1], zc], [half[0], 0.01, hz]),
        ]
    ):
        b = scene.create_actor_builder()
        b.add_box_visual(half_size=hs, material=_material(rng, 0.5))
        static(b, f"wall{j}", sapien.Pose(pos))
    tx, ty = rng.uniform(0.3, 0.7), rng.uniform(0.25, 0.5)
    b = scene.create_actor_builder()
    b.add_box_visual(half_size=[tx, ty, 0.02], material=_material(rng, 0.6))
    static(b, "table", sapien.Pose([0, 0, -0.02]))

    for i in range(int(rng.integers(cfg.objects[0], cfg.objects[1] + 1))):
        kind = PRIMITIVES[int(rng.integers(len(PRIMITIVES)))]
        b = scene.create_actor_builder()
        mat = _material(rng)
        size = rng.uniform(0.02, 0.12)
        if kind == "box":
            hs = rng.uniform(0.015, 0.12, 3)
            b.add_box_visual(half_size=hs.tolist(), material=mat)
            z = hs[2]
        elif kind == "sphere":
            b.add_sphere_visual(radius=size, material=mat)
            z = size
        else:
            hl = rng.uniform(0.02, 0.12)
            getattr(b, f"add_{kind}_visual")(radius=size * 0.7, half_length=hl, material=mat)
            z = size * 0.7
        yaw = rng.uniform(0, 2 * np.pi)
        pose = sapien.Pose(
            [rng.uniform(-tx, tx) * 0.9, rng.uniform(-ty, ty) * 0.9, z],
            [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)],
        )
        static(b, f"obj{i}", pose)

    # camera rig around a look-at point on the table: context cameras spread in azimuth like arm cameras
    look = np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.1, 0.1), rng.uniform(0.0, 0.1)])
    az0 = rng.uniform(0, 2 * np.pi)
    spread = rng.uniform(np.pi / 4, 3 * np.pi / 2)
    n = cfg.views
    azs = [az0 + spread * (i / max(cfg.context_views - 1, 1)) for i in range(cfg.context_views)]
    azs += list(az0 + rng.uniform(0, spread, cfg.target_views))
    fovy = np.deg2rad(rng.uniform(*cfg.fovy_deg))
    rgb = np.zeros((n, cfg.height, cfg.width, 3), np.uint8)
    depth = np.zeros((n, cfg.height, cfg.width), np.float32)
    Ks = np.zeros((n, 3, 3), np.float32)
    poses = np.zeros((n, 4, 4), np.float32)
    cams = []
    for i, az in enumerate(azs):
        r = rng.uniform(*cfg.cam_distance)
        el = np.deg2rad(rng.uniform(*cfg.cam_elevation_deg))
        eye = look + r * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        jitter = rng.normal(scale=0.05, size=3)
        T = look_at(eye, look + jitter)
        cam = scene.add_camera(f"cam{i}", cfg.width, cfg.height, float(fovy), 0.01, 20.0)
        cam.set_entity_pose(_sapien_pose(T))
        cams.append(cam)
    scene.update_render()
    for i, cam in enumerate(cams):
        cam.take_picture()
        color = cam.get_picture("Color")[..., :3]
        # the picture format is process-global: ManiSkill switches "Color" to r8g8b8a8unorm (uint8) when
        # it builds an env, SAPIEN's own default is float in [0, 1]; accept both
        rgb[i] = color if color.dtype == np.uint8 else (np.clip(color, 0, 1) * 255 + 0.5).astype(np.uint8)
        pos = cam.get_picture("PositionSegmentation")
        z = -pos[..., 2].astype(np.float32) / 1000.0  # OpenGL camera z, millimetres
        depth[i] = np.where(z > 0, z, 0.0)
        Ks[i] = cam.get_intrinsic_matrix()
        ext = np.eye(4)
        ext[:3] = cam.get_extrinsic_matrix()  # OpenCV cam_from_world
        poses[i] = np.linalg.inv(ext)
    _KEEPALIVE[:] = [scene]
    return {"rgb": rgb, "depth": depth, "K": Ks, "world_from_cam": poses}


# --------------------------------------------------------------------------------------------------
# the cached dataset
# --------------------------------------------------------------------------------------------------


def _shard_path(root: Path, i: int) -> Path:
    return root / f"shard_{i:05d}.npz"


def generate_scenes(
    root: str | Path, cfg: SceneConfig, seed: int = 0, progress: bool = True, max_shards: int | None = None
) -> Path:
    """Render every missing shard of the dataset at `root` (resumable). Returns `root`.

    A dataset made with another config or seed is refused rather than mixed.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    manifest = {
        "format": FORMAT,
        "version": GENERATOR_VERSION,
        "config": to_dict(cfg),
        "seed": seed,
        "versions": package_versions(),
    }
    mpath = root / MANIFEST
    if mpath.exists():
        old = json.loads(mpath.read_text())
        if (old.get("config"), old.get("seed"), old.get("version")) != (
            manifest["config"],
            seed,
            GENERATOR_VERSION,
        ):
            raise MismatchError(
                f"{mpath}: scene dataset was generated with another config/seed/generator "
                f"version; use a new --out"
            )
    else:
        atomic_write_json(mpath, manifest)
    todo = [i for i in range(cfg.num_shards) if not _shard_path(root, i).exists()]
    if max_shards is not None:
        todo = todo[:max_shards]
    from tqdm.auto import tqdm

    t0, made = time.perf_counter(), 0
    for i in tqdm(todo, desc="scenes", unit="shard", disable=not progress):
        start = i * cfg.scenes_per_shard
        count = min(cfg.scenes_per_shard, cfg.num_scenes - start)
        items = [render_scene(cfg, seed * 1_000_003 + start + j) for j in range(count)]
        arrays = {k: np.stack([it[k] for it in items]) for k in items[0]}
        arrays["depth"] = arrays["depth"].astype(np.float16)
        with atomic_path(_shard_path(root, i)) as tmp:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, **arrays)
        made += count
    if made:
        stats = {"scenes_rendered": made, "seconds": time.perf_counter() - t0}
        atomic_write_json(root / "last_generation.json", stats)
    return root


class SceneDataset:
    """Random access to a generated scene dataset. Item: dict of numpy arrays, context views first."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        mpath = self.root / MANIFEST
        if not mpath.is_file():
            raise BadInputError(
                f"{self.root} is not a scene dataset (no {MANIFEST}); "
                "run `gaudp-workbench train-recon scenes` first",
                field="scenes",
            )
        meta = json.loads(mpath.read_text())
        if meta.get("format") != FORMAT:
            raise MismatchError(f"{mpath}: format {meta.get('format')!r}, expected {FORMAT!r}")
        from gaudp.config import from_dict

        self.cfg = from_dict(SceneConfig, meta["config"])
        self.shards = [i for i in range(self.cfg.num_shards) if _shard_path(self.root, i).exists()]
        if not self.shards:
            raise BadInputError(f"{self.root} has no rendered shards yet", field="scenes")
        self._cache: dict[int, dict[str, np.ndarray]] = {}
        self._index = []
        for i in self.shards:
            count = min(self.cfg.scenes_per_shard, self.cfg.num_scenes - i * self.cfg.scenes_per_shard)
            self._index += [(i, j) for j in range(count)]

    def __len__(self) -> int:
        return len(self._index)

    def _shard(self, i: int) -> dict[str, np.ndarray]:
        if i not in self._cache:
            try:
                with np.load(_shard_path(self.root, i)) as z:
                    self._cache[i] = {k: z[k] for k in z.files}
            except Exception as e:  # zip / zlib errors are the corruption signal
                raise CorruptArtifactError(f"{_shard_path(self.root, i)}: unreadable shard ({e})") from e
            if len(self._cache) > 64:
                self._cache.pop(next(iter(self._cache)))
        return self._cache[i]

    def __getitem__(self, idx: int) -> dict[str, np.ndarray]:
        i, j = self._index[idx]
        s = self._shard(i)
        out = {k: v[j] for k, v in s.items()}
        out["depth"] = out["depth"].astype(np.float32)
        return out

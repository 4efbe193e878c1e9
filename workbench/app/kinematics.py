"""End-effector positions for the overlays: executed path and each predicted chunk's path.

Executed positions come from `StepRecord.info["tcp_pos"]` (A, 3) when the rollout stored them; otherwise,
and always for predicted chunks (they are joint targets), forward kinematics of the Panda with SAPIEN's
own Pinocchio model, placed by `EpisodeRecord.meta["agent_base_poses"]` (A, 4, 4) world_from_base.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from gaudp.types import EpisodeRecord

TCP_LINK = "panda_hand_tcp"


class PandaFK:
    """TCP positions of a Panda from joint values; built lazily, shared, guarded by a lock."""

    _lock = threading.Lock()
    _model = None
    _tcp_index = -1

    @classmethod
    def _load(cls):
        if cls._model is None:
            import importlib.util

            import sapien
            from sapien import physx

            class _PhysicsOnlyScene(sapien.Scene):
                # No render system: creating one here would claim the render device before ManiSkill
                # does ("only supports single-GPU rendering"), and the wrapper's __del__ assumes one exists.
                def __del__(self) -> None:
                    pass

            # find ManiSkill's Panda without importing mani_skill (seconds of import for one file path)
            ms_dir = Path(importlib.util.find_spec("mani_skill").submodule_search_locations[0])
            urdf = ms_dir / "assets/robots/panda/panda_v2.urdf"
            scene = _PhysicsOnlyScene([physx.PhysxCpuSystem()])
            builders, _, _ = scene.create_urdf_loader().parse(str(urdf))
            for link in builders[0].link_builders:
                link.visual_records = []  # kinematics only: no meshes to load, nothing to render
            robot = builders[0].build()
            cls._tcp_index = [link.name for link in robot.get_links()].index(TCP_LINK)
            cls._model = robot.create_pinocchio_model()
            cls._scene = scene  # keep the articulation's scene alive
        return cls._model

    @classmethod
    def ready(cls) -> bool:
        """Whether the model is loaded (the load imports SAPIEN, about a second the first frame need not wait)."""
        return cls._model is not None

    @classmethod
    def warm_up(cls) -> None:
        with cls._lock:
            cls._load()

    @classmethod
    def tcp_positions(cls, joints: np.ndarray) -> np.ndarray:
        """joints (..., >=7) arm joint values -> (..., 3) TCP positions in the arm's base frame."""
        joints = np.asarray(joints, dtype=np.float64)
        flat = joints.reshape(-1, joints.shape[-1])
        out = np.empty((flat.shape[0], 3))
        with cls._lock:
            model = cls._load()
            for i, q in enumerate(flat):
                full = np.zeros(9)
                full[:7] = q[:7]
                full[7:] = 0.04
                model.compute_forward_kinematics(full)
                out[i] = model.get_link_pose(cls._tcp_index).p
        return out.reshape(*joints.shape[:-1], 3)


def base_poses(record: EpisodeRecord) -> np.ndarray:
    """(A, 4, 4) world_from_base; identity for arms the record does not place (then paths are base-relative)."""
    A = len(record.agent_names)
    poses = record.meta.get("agent_base_poses")
    if poses is None:
        return np.tile(np.eye(4), (A, 1, 1))
    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape != (A, 4, 4):
        from gaudp.errors import CorruptArtifactError

        raise CorruptArtifactError(f"record meta agent_base_poses: expected ({A}, 4, 4), got {poses.shape}")
    return poses


def _to_world(points_base: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """points (A, ..., 3) in each arm's base frame -> world."""
    R, t = poses[:, :3, :3], poses[:, :3, 3]
    shape = points_base.shape
    p = points_base.reshape(shape[0], -1, 3)
    return (np.einsum("aij,anj->ani", R, p) + t[:, None]).reshape(shape)


def needs_fk(record: EpisodeRecord) -> bool:
    """Whether some step has joint values but no stored TCP position (store replays)."""
    return any(
        s.qpos is not None and not (s.info and s.info.get("tcp_pos") is not None) for s in record.steps
    )


def executed_ee_path(record: EpisodeRecord, use_fk: bool = True) -> np.ndarray:
    """(T, A, 3) world TCP position at every step; NaN where neither tcp_pos nor qpos is known
    (and, with use_fk=False, where only qpos is)."""
    A = len(record.agent_names)
    out = np.full((record.num_steps, A, 3), np.nan)
    poses = None
    for i, s in enumerate(record.steps):
        tcp = s.info.get("tcp_pos") if s.info else None
        if tcp is not None:
            out[i] = np.asarray(tcp, dtype=np.float64).reshape(A, 3)
        elif s.qpos is not None and use_fk:
            poses = base_poses(record) if poses is None else poses
            out[i] = _to_world(PandaFK.tcp_positions(s.qpos[:, :7]), poses)
    return out


def chunk_ee_path(record: EpisodeRecord, index: int) -> np.ndarray | None:
    """(A, Ta, 3) world TCP path of the chunk predicted at step `index`, or None if no policy call there."""
    chunk = record.steps[index].predicted_chunk
    if chunk is None:
        return None
    return _to_world(PandaFK.tcp_positions(np.asarray(chunk)[..., :7]), base_poses(record))


class RecordPaths:
    """One record's overlay paths, made once per record and shared by every panel that draws them.

    Kinematics load late (after the first frame): until then `executed` is NaN where only joint values are
    known, `wants_fk` says whether loading would fill it in, and `chunk` answers None.
    """

    def __init__(self, record: EpisodeRecord) -> None:
        self.record = record
        self.with_fk = PandaFK.ready()
        self.executed = executed_ee_path(record, use_fk=self.with_fk)  # (T, A, 3)
        self._chunks: dict[int, np.ndarray | None] = {}

    @property
    def wants_fk(self) -> bool:
        return not self.with_fk and needs_fk(self.record)

    def chunk(self, index: int) -> np.ndarray | None:
        """(A, Ta, 3) path of the chunk predicted at step `index` (cached); None without one, or before FK."""
        if index < 0 or not PandaFK.ready():
            return None
        if index not in self._chunks:
            self._chunks[index] = chunk_ee_path(self.record, index)
        return self._chunks[index]

"""EpisodeRecord -> .rrd: an offline, scrubbable archive of a rollout for rerun's viewer.

Layout (entity paths): /world (Z up), /world/cams/<cam> (Transform3D + Pinhole, static) with /rgb,
/depth and /pred (projected chunk, LineStrips2D); /world/gaussians/<model> (GaussianSplats3D, xyzw
quaternions, placed by a Transform3D into the world); /world/pred/<agent> and /world/exec/<agent>
(LineStrips3D); /dispatch/<agent>/<channel>; /robot/<agent>/{qpos,action,gripper} and /metrics/...
(Scalars); /log (TextLog). Timelines: `step` (sequence) and `sim_time` (duration).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from gaudp.errors import BadInputError
from gaudp.io import atomic_path
from gaudp.types import EpisodeRecord
from workbench.app import kinematics, views

DEFAULT_DIR = Path("recordings")
APP_ID = "gaudp_workbench"


def policy_tag(record: EpisodeRecord) -> str:
    """Which policy played `record`, as a file-name part: its checkpoint's name (the run's, for a step
    folder) and a short digest of the checkpoint's full path, so two policies' episodes of one seed get two
    files and two recording ids (the viewer merges recordings that share an id); '' without a checkpoint."""
    import hashlib

    ckpt = (record.meta.get("replay") or {}).get("ckpt") or record.meta.get("ckpt")
    if not ckpt:
        return ""
    p = Path(str(ckpt))
    name = p.parent.parent.name if p.name.startswith("step_") and p.parent.name == "checkpoints" else p.name
    digest = hashlib.sha1(str(ckpt).encode()).hexdigest()[:8]
    return "".join(ch if ch.isalnum() or ch in "-_." else "-" for ch in name) + f"-{digest}"


def _stem(record: EpisodeRecord, what: str) -> str:
    tag = policy_tag(record)
    return f"{record.task}_seed{record.seed}_{what}" + (f"_{tag}" if tag else "")


def _wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 1:], q[..., :1]], -1)


def blueprint(record: EpisodeRecord):
    """Opens on: 3-D world | camera images with overlays, dispatched grids, scalars and the event log."""
    import rerun.blueprint as rrb

    cams = [rrb.Spatial2DView(origin=f"/world/cams/{c}", name=c) for c in record.cameras]
    dispatch = [
        rrb.Grid(
            *[rrb.Spatial2DView(origin=f"/dispatch/{a}/{c}", name=c) for c in views.GRID_CHANNELS],
            name=f"dispatch {a}",
            grid_columns=3,
        )
        for a in record.agent_names
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="world"),
            rrb.Vertical(
                rrb.Grid(*cams, grid_columns=2),
                rrb.Tabs(
                    rrb.TimeSeriesView(origin="/robot", name="joints"),
                    rrb.TimeSeriesView(origin="/metrics", name="metrics"),
                    *dispatch,
                    rrb.TextDocumentView(origin="/recon", name="recon"),
                ),
                rrb.TextLogView(origin="/log", name="events"),
                row_shares=[3, 2, 1],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="step"),
        collapse_panels=True,
    )


def write_rrd(
    record: EpisodeRecord,
    path: str | os.PathLike | None = None,
    *,
    gaussians_every: int = 1,
    max_gaussians: int | None = 200_000,
    depth: bool = True,
    jpeg_quality: int = 90,
    recording_id: str | None = None,
) -> Path:
    """Write `record` as an .rrd (atomic). Returns the path.

    `gaussians_every` logs every k-th Gaussian field only (a 65k-splat field costs ~2.9 MB a step);
    `max_gaussians` subsamples each logged field evenly.
    """
    import rerun as rr

    if record.num_steps == 0:
        raise BadInputError("write_rrd record: it has no steps")
    if gaussians_every < 1:
        raise BadInputError(f"write_rrd gaussians_every: expected >= 1, got {gaussians_every}")
    path = Path(path) if path is not None else DEFAULT_DIR / f"{_stem(record, record.source)}.rrd"
    path = path if path.suffix == ".rrd" else path.with_suffix(".rrd")
    rid = recording_id or _stem(record, record.source)
    dt = float(record.meta.get("control_dt", 0.05))
    exec_path = kinematics.executed_ee_path(record)
    with atomic_path(path) as tmp:
        rec = rr.RecordingStream(APP_ID, recording_id=rid)
        rec.save(str(tmp), default_blueprint=blueprint(record))
        try:
            _log_static(rec, record)
            logged_fields = 0
            for i, s in enumerate(record.steps):
                rec.set_time("step", sequence=int(s.step))
                rec.set_time("sim_time", duration=s.step * dt)
                _log_cameras(rec, record, i, depth, jpeg_quality)
                _log_robot(rec, record, i, exec_path)
                models = views.models_at(s)
                if models and logged_fields % gaussians_every == 0:
                    _log_gaussians(rec, record, i, models, max_gaussians)
                if models:
                    logged_fields += 1
                _log_events(rec, record, i)
            rec.flush()
        finally:
            rec.disconnect()
    return path


def log_camera(rec, entity: str, cam) -> None:
    """A camera's pose and pinhole (OpenCV RDF axes) at `entity`, once for the whole recording."""
    import rerun as rr

    T = np.asarray(cam.world_from_cam, dtype=np.float64)
    rec.log(entity, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=True)
    rec.log(
        entity,
        rr.Pinhole(
            image_from_camera=np.asarray(cam.K, dtype=np.float64),
            resolution=[cam.width, cam.height],
            camera_xyz=rr.ViewCoordinates.RDF,
        ),
        static=True,
    )


def _log_static(rec, record: EpisodeRecord) -> None:
    import rerun as rr

    rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for name, cam in record.cameras.items():
        log_camera(rec, f"/world/cams/{name}", cam)
    rec.log(
        "/recon", rr.TextDocument(views.recon_markdown(record), media_type=rr.MediaType.MARKDOWN), static=True
    )
    recon = record.meta.get("recon") or {}
    for group in ("inputs", "gt"):
        for cam, img in (recon.get(group) or {}).items():
            rec.log(f"/recon/{group}/{cam}", rr.Image(np.asarray(img)), static=True)
    for model, imgs in (recon.get("renders") or {}).items():
        for cam, img in imgs.items():
            rec.log(f"/recon/renders/{model}/{cam}", rr.Image(np.asarray(img)), static=True)
    names = [f"q{j}" for j in range(9)]
    for a in record.agent_names:
        rec.log(f"/robot/{a}/qpos", rr.SeriesLines(names=names), static=True)
        rec.log(
            f"/robot/{a}/action", rr.SeriesLines(names=[f"a{j}" for j in range(7)] + ["grip"]), static=True
        )
    rec.log(
        "/log",
        rr.TextLog(
            f"{record.task} seed {record.seed} ({record.source}): "
            f"{'success' if record.success else 'failure'} in {record.num_steps} steps"
        ),
    )


def _log_cameras(rec, record: EpisodeRecord, i: int, depth: bool, jpeg_quality: int) -> None:
    import rerun as rr

    s = record.steps[i]
    chunk = kinematics.chunk_ee_path(record, i) if s.predicted_chunk is not None else None
    for name, cam in record.cameras.items():
        if name in s.rgb:
            rec.log(f"/world/cams/{name}/rgb", rr.Image(s.rgb[name]).compress(jpeg_quality=jpeg_quality))
        if depth and name in s.depth:
            rec.log(
                f"/world/cams/{name}/depth", rr.DepthImage(np.asarray(s.depth[name], np.float32), meter=1.0)
            )
        if chunk is not None:
            strips = [views.project_path(cam, p) for p in chunk]
            rec.log(
                f"/world/cams/{name}/pred",
                rr.LineStrips2D(
                    [st[np.isfinite(st).all(-1)] for st in strips],
                    colors=[views.agent_color(a) for a in range(len(strips))],
                ),
            )


def _log_robot(rec, record: EpisodeRecord, i: int, exec_path: np.ndarray) -> None:
    import rerun as rr

    s = record.steps[i]
    for a, name in enumerate(record.agent_names):
        col = views.agent_color(a)
        if s.qpos is not None:
            rec.log(f"/robot/{name}/qpos", rr.Scalars(np.asarray(s.qpos[a], np.float64)))
        if s.action is not None:
            rec.log(f"/robot/{name}/action", rr.Scalars(np.asarray(s.action[a], np.float64)))
            rec.log(f"/robot/{name}/gripper", rr.Scalars(float(s.action[a][-1])))
        path = exec_path[: i + 1, a]
        path = path[np.isfinite(path).all(-1)]
        if len(path):
            rec.log(f"/world/exec/{name}", rr.LineStrips3D([path], colors=[col], radii=0.003))
            rec.log(f"/world/ee/{name}", rr.Points3D(path[-1:], colors=[col], radii=0.008))
    if s.predicted_chunk is not None:
        chunk = kinematics.chunk_ee_path(record, i)
        rec.log(
            "/world/pred",
            rr.LineStrips3D(
                list(chunk),
                colors=[views.agent_color(a) for a in range(len(chunk))],
                radii=0.004,
                labels=list(record.agent_names),
            ),
        )
    if s.policy_latency_s is not None:
        rec.log("/metrics/policy_latency_s", rr.Scalars(float(s.policy_latency_s)))
    rec.log("/metrics/success", rr.Scalars(float(s.success)))


def log_splats(rec, root: str, step, models: dict, max_gaussians: int | None) -> None:
    """One step's Gaussians, one entity per model under `root` (e.g. /world/gaussians), posed by the frame
    they are expressed in; near-transparent ones dropped, the rest thinned evenly to max_gaussians."""
    import rerun as rr

    T = step.gaussians_frame_world_from
    T = np.eye(4) if T is None else np.asarray(T, dtype=np.float64)
    for model, g in models.items():
        idx = np.flatnonzero(g["opacities"].reshape(-1) > 1.0 / 255)
        if max_gaussians is not None and len(idx) > max_gaussians:
            idx = idx[np.linspace(0, len(idx) - 1, max_gaussians).astype(np.int64)]
        rgba = np.concatenate([g["colors"].reshape(-1, 3)[idx], g["opacities"].reshape(-1, 1)[idx]], -1)
        ent = f"{root}/{model}"
        rec.log(ent, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        rec.log(
            ent,
            rr.GaussianSplats3D(
                centers=g["means"].reshape(-1, 3)[idx],
                scales=g["scales"].reshape(-1, 3)[idx],
                quaternions=_wxyz_to_xyzw(g["quats"].reshape(-1, 4)[idx]),
                colors=(np.clip(rgba, 0, 1) * 255).astype(np.uint8),
            ),
        )


def _log_gaussians(rec, record: EpisodeRecord, i: int, models: dict, max_gaussians: int | None) -> None:
    import rerun as rr

    s = record.steps[i]
    log_splats(rec, "/world/gaussians", s, models, max_gaussians)
    for a, grids in views.dispatched_grids(s, len(record.agent_names)).items():
        name = record.agent_names[a] if a < len(record.agent_names) else f"agent{a}"
        for chan, grid in grids.items():
            rec.log(f"/dispatch/{name}/{chan}", rr.Image(views.grid_channel_image(grid, chan)))


def _log_events(rec, record: EpisodeRecord, i: int) -> None:
    import rerun as rr

    s = record.steps[i]
    if record.first_success_step() == s.step:
        rec.log("/log", rr.TextLog(f"success at step {s.step}", level=rr.TextLogLevel.INFO))
    if s.info and s.info.get("failure"):
        rec.log(
            "/log", rr.TextLog(f"failure at step {s.step}: {s.info['failure']}", level=rr.TextLogLevel.ERROR)
        )
    if i == record.num_steps - 1 and not record.success:
        rec.log(
            "/log", rr.TextLog(f"episode ended without success at step {s.step}", level=rr.TextLogLevel.WARN)
        )

"""Two rollouts of one seed (A and B) -> one .rrd whose blueprint opens on the comparison.

Layout (entity paths): /world (Z up) with /world/A and /world/B each holding gaussians/<model>
(GaussianSplats3D), pred and exec (LineStrips3D, A cyan, B magenta); /cams/<cam>/<A|B> (Pinhole, static)
with rgb and both policies' chunks projected into that picture (pred_A, pred_B); /metrics/<A|B>/success
(Scalars); /legend (markdown); /log (TextLog). Both are logged on one `step` timeline, so rerun's
latest-at view holds the shorter episode on its last step while the longer one plays on. The camera
pictures live outside /world, so the 3-D views show the fields without image planes in front of them.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from gaudp.errors import BadInputError
from gaudp.io import atomic_path
from gaudp.types import EpisodeRecord
from workbench.app import compare_views as cv
from workbench.app import kinematics, views
from workbench.rerun_log import APP_ID, log_camera, log_splats, policy_tag

DEFAULT_DIR = Path("recordings")


def compare_blueprint(a: EpisodeRecord):
    """Two 3-D views (A's field with both chunks, B's likewise) beside every camera's A and B pictures."""
    import rerun.blueprint as rrb

    def world(me: str, other: str):
        return rrb.Spatial3DView(
            origin="/world",
            name=f"{me}: field + both chunks",
            contents=["+ /world/**", f"- /world/{other}/gaussians/**"],
        )

    cams = [
        rrb.Spatial2DView(origin=f"/cams/{c}/{who}", name=f"{c} · {who}")
        for c in a.cameras
        for who in cv.NAMES
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(world("A", "B"), world("B", "A")),
            rrb.Vertical(
                rrb.Grid(*cams, grid_columns=2),
                rrb.Horizontal(
                    rrb.TextDocumentView(origin="/legend", name="legend"),
                    rrb.TimeSeriesView(origin="/metrics", name="success"),
                    rrb.TextLogView(origin="/log", name="events"),
                ),
                row_shares=[4, 1],
            ),
            column_shares=[2, 3],
        ),
        rrb.TimePanel(timeline="step"),
        collapse_panels=True,
    )


def legend_text(labels: tuple[str, str], records: tuple[EpisodeRecord, EpisodeRecord]) -> str:
    a = records[0]
    return (
        f"### {a.task}, seed {a.seed}\n\n"
        + cv.legend_markdown(labels, records)
        + "\n\nEach camera shows A's picture and B's, both with both policies' predicted chunks."
    )


def write_compare_rrd(
    a: EpisodeRecord,
    b: EpisodeRecord,
    path: str | os.PathLike | None = None,
    *,
    labels: tuple[str, str] = cv.NAMES,
    max_gaussians: int | None = 100_000,
    jpeg_quality: int = 85,
) -> Path:
    """Write the comparison of `a` and `b` (same task and seed) as one .rrd (atomic). Returns the path."""
    import rerun as rr

    if a.task != b.task or a.seed != b.seed:
        raise BadInputError(
            f"compare: A is {a.task} seed {a.seed} and B {b.task} seed {b.seed}; need the same"
        )
    if a.num_steps == 0 or b.num_steps == 0:
        raise BadInputError("compare: a record has no steps")
    stem = f"{a.task}_seed{a.seed}_compare_{policy_tag(a) or 'a'}_vs_{policy_tag(b) or 'b'}"
    path = Path(path) if path is not None else DEFAULT_DIR / f"{stem}.rrd"
    path = path if path.suffix == ".rrd" else path.with_suffix(".rrd")
    pair = (a, b)
    executed = [kinematics.executed_ee_path(r) for r in pair]
    with atomic_path(path) as tmp:
        rec = rr.RecordingStream(APP_ID, recording_id=stem)
        rec.save(str(tmp), default_blueprint=compare_blueprint(a))
        try:
            _log_static(rec, pair, labels)
            chunks: list[np.ndarray | None] = [None, None]
            for t in range(max(a.num_steps, b.num_steps)):
                rec.set_time("step", sequence=t)
                fresh = [t < r.num_steps and r.steps[t].predicted_chunk is not None for r in pair]
                for i, r in enumerate(pair):
                    if fresh[i]:
                        chunks[i] = kinematics.chunk_ee_path(r, t)
                for i, r in enumerate(pair):
                    if t < r.num_steps:
                        _log_step(rec, r, i, t, executed[i], chunks, fresh, max_gaussians, jpeg_quality)
                    else:  # its episode is over; the other's new chunks still reach its last pictures
                        _log_chunks_in_cameras(rec, r, i, chunks, fresh)
            rec.flush()
        finally:
            rec.disconnect()
    return path


def _log_static(rec, pair: tuple[EpisodeRecord, EpisodeRecord], labels: tuple[str, str]) -> None:
    import rerun as rr

    rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for name, cam in pair[0].cameras.items():
        for who in cv.NAMES:
            log_camera(rec, f"/cams/{name}/{who}", cam)
    rec.log(
        "/legend", rr.TextDocument(legend_text(labels, pair), media_type=rr.MediaType.MARKDOWN), static=True
    )
    for i, who in enumerate(cv.NAMES):
        rec.log(
            f"/metrics/{who}/success",
            rr.SeriesLines(colors=[cv.COMPARE_COLORS[i]], names=[f"{who} success"]),
            static=True,
        )
        rec.log("/log", rr.TextLog(f"{who}: {labels[i]}: {cv.outcome(pair[i])}"), static=True)


def _log_chunks_in_cameras(rec, r: EpisodeRecord, i: int, chunks: list, fresh: list[bool]) -> None:
    """Each chunk predicted at this step (A's and B's), projected into side i's camera pictures."""
    import rerun as rr

    who = cv.NAMES[i]
    for name, cam in r.cameras.items():
        for j, chunk in enumerate(chunks):
            if chunk is not None and fresh[j]:  # each chunk drawn into both pictures when it is predicted
                strips = [views.project_path(cam, p) for p in chunk]
                rec.log(
                    f"/cams/{name}/{who}/pred_{cv.NAMES[j]}",
                    rr.LineStrips2D(
                        [st[np.isfinite(st).all(-1)] for st in strips],
                        colors=[cv.COMPARE_COLORS[j]] * len(strips),
                        labels=[f"{cv.NAMES[j]} {a}" for a in r.agent_names[: len(strips)]],
                    ),
                )


def _log_step(
    rec,
    r: EpisodeRecord,
    i: int,
    t: int,
    executed: np.ndarray,
    chunks: list,
    fresh: list[bool],
    max_gaussians: int | None,
    jpeg_quality: int,
) -> None:
    import rerun as rr

    who, col = cv.NAMES[i], cv.COMPARE_COLORS[i]
    s = r.steps[t]
    for name in r.cameras:
        if name in s.rgb:
            rec.log(f"/cams/{name}/{who}/rgb", rr.Image(s.rgb[name]).compress(jpeg_quality=jpeg_quality))
    _log_chunks_in_cameras(rec, r, i, chunks, fresh)
    if fresh[i] and chunks[i] is not None:
        rec.log(
            f"/world/{who}/pred",
            rr.LineStrips3D(
                list(chunks[i]),
                colors=[col] * len(chunks[i]),
                radii=0.004,
                labels=[f"{who} {a}" for a in r.agent_names],
            ),
        )
    path = [p[np.isfinite(p).all(-1)] for p in executed[: t + 1].transpose(1, 0, 2)]
    if any(len(p) for p in path):
        rec.log(f"/world/{who}/exec", rr.LineStrips3D(path, colors=[col // 2 + 60] * len(path), radii=0.003))
    rec.log(f"/metrics/{who}/success", rr.Scalars(float(s.success)))
    if r.first_success_step() == s.step:
        rec.log("/log", rr.TextLog(f"{who}: success at step {s.step}", level=rr.TextLogLevel.INFO))
    if t == r.num_steps - 1 and not r.success:
        rec.log(
            "/log", rr.TextLog(f"{who}: ended without success at step {s.step}", level=rr.TextLogLevel.WARN)
        )
    log_splats(rec, f"/world/{who}/gaussians", s, views.models_at(s), max_gaussians)

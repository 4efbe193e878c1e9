"""Pure functions for an A/B comparison of two rollouts of one seed (arrays and images, no viser).

Both rollouts start from the same reset, so step t of one is step t of the other; the shorter one is held
on its last step so one timeline spans both. Each policy has one colour (A cyan, B magenta, apart from
the agent colours), and its predicted chunk is drawn in that colour into both policies' camera images.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from gaudp.types import Camera, EpisodeRecord
from workbench.app import views

COMPARE_COLORS = (np.array([0, 210, 255], np.uint8), np.array([255, 40, 200], np.uint8))  # A, B
NAMES = ("A", "B")
COLOR_NAMES = ("cyan", "magenta")


def pad_record(record: EpisodeRecord, num_steps: int) -> EpisodeRecord:
    """`record` held on its last step up to `num_steps` steps (a copy; the held steps carry no new chunk, field
    or failure flag, and info["held_from"] names the step they hold)."""
    if record.num_steps >= num_steps or record.num_steps == 0:
        return record
    last = record.steps[-1]
    info = {k: v for k, v in last.info.items() if k != "failure"}
    held = [
        dataclasses.replace(
            last,
            step=last.step + 1 + i,
            predicted_chunk=None,
            gaussians=None,
            gaussians_frame_world_from=None,
            dispatched=None,
            policy_latency_s=None,
            info={**info, "held_from": last.step},
        )
        for i in range(num_steps - record.num_steps)
    ]
    return dataclasses.replace(record, steps=[*record.steps, *held], meta=dict(record.meta))


def step_at(record: EpisodeRecord, t: int) -> int:
    """Index of the step shown at timeline position t (the last one once the record has ended)."""
    return int(np.clip(t, 0, record.num_steps - 1))


def _draw_label(img: np.ndarray, text: str, color: np.ndarray, origin: tuple[int, int], scale: float) -> None:
    import cv2

    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    x, y = origin
    cv2.rectangle(img, (x - 2, y - h - 3), (x + w + 2, y + base), (20, 20, 20), -1)
    cv2.putText(
        img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, tuple(int(c) for c in color), 1, cv2.LINE_AA
    )


def ab_image(
    camera: Camera,
    images: tuple[np.ndarray, np.ndarray],
    chunks: tuple[np.ndarray | None, np.ndarray | None],
    width: int,
    labels: tuple[str, str] = NAMES,
) -> np.ndarray:
    """One camera, both policies side by side (A left, B right), each picture with both predicted chunks
    ((A, Ta, 3) world paths or None) in the policies' colours, and a legend strip underneath."""
    half = max(16, width // 2)
    scale = half / camera.width
    thick = max(1, half // 128)
    paths = [
        [views.project_path(camera, p) * scale for p in chunk] if chunk is not None else []
        for chunk in chunks
    ]
    cols = [[COMPARE_COLORS[i]] * len(p) for i, p in enumerate(paths)]
    halves = []
    for i, img in enumerate(images):
        big = views.upscale(np.asarray(img), half)
        big = views.draw_paths(big, paths[0] + paths[1], cols[0] + cols[1], thickness=thick)
        _draw_label(big, NAMES[i], COMPARE_COLORS[i], (4, 14), 0.45)
        halves.append(big)
    row = np.concatenate(halves, 1)
    return np.concatenate([row, legend_strip(row.shape[1], labels)], 0)


def legend_strip(width: int, labels: tuple[str, str]) -> np.ndarray:
    """A dark strip naming A and B in their colours, with a line sample of each."""
    import cv2

    strip = np.full((34, width, 3), 25, np.uint8)
    for i, label in enumerate(labels):
        y = 13 + 16 * i
        cv2.line(strip, (6, y - 4), (26, y - 4), tuple(int(c) for c in COMPARE_COLORS[i]), 3, cv2.LINE_AA)
        text = f"{NAMES[i]}: {label}"
        while len(text) > 8 and cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.38, 1)[0][0] > width - 40:
            text = text[:-2]
        cv2.putText(strip, text, (32, y), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (235, 235, 235), 1, cv2.LINE_AA)
    return strip


def outcome(record: EpisodeRecord) -> str:
    """'success at step 52' or 'failure after 500 steps' (of the record before any holding)."""
    real = [s for s in record.steps if "held_from" not in s.info]
    first = next((s.step for s in real if s.success), None)
    return (
        f"success at step {first}"
        if record.success and first is not None
        else f"failure after {len(real)} steps"
    )


def legend_markdown(labels: tuple[str, str], records: tuple[EpisodeRecord, EpisodeRecord]) -> str:
    rows = [f"| **{NAMES[i]}** ({COLOR_NAMES[i]}) | {labels[i]} | {outcome(records[i])} |" for i in range(2)]
    return "| | policy | outcome |\n|---|---|---|\n" + "\n".join(rows)

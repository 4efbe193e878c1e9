"""Screenshots of the results view and the A/B comparison for the README, from the real app in headless chromium.

    .venv/bin/python scripts/readme_results_screenshots.py --results results/cpu-lb-frames

Serves what bare `serve` opens (the bundled record) with the Results tab on `--results`, then writes, as JPEGs
under docs/img/: readme_opening.jpg (the opening view), readme_results_tab.jpg (a cell and its episodes),
readme_failure.jpg (one of its failures replayed, mid-episode) and readme_compare.jpg (that seed, the cell's
policy against another of the task, in the Compare tab). Replays go through the usual cache, so a second run
takes seconds.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", type=Path, default=ROOT / "results" / "cpu-lb-frames")
    p.add_argument("--record", type=Path, default=ROOT / "recordings" / "sample_LiftBarrier-rf_seed1000.npz")
    p.add_argument("--cell", default="GauDP · 94/100", help="the row to click (the start of its label)")
    p.add_argument("--seed", type=int, default=1012, help="the failure to open and compare on")
    p.add_argument("--against", default="DP (", help="the Compare tab's B (the start of its label)")
    p.add_argument("--step", type=int, default=25, help="timeline step of the failure and compare shots")
    p.add_argument("--out-dir", type=Path, default=ROOT / "docs" / "img")
    p.add_argument("--cache-dir", type=Path, default=None)
    args = p.parse_args(argv)

    from scripts.headless_chromium import require_chromium, served_page
    from workbench.app.record_io import load_record
    from workbench.app.replays import ResultsSource
    from workbench.app.server import AppConfig

    chromium = require_chromium()
    rec = load_record(args.record)
    results = ResultsSource(args.results, args.cache_dir)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    out = {
        name: args.out_dir / f"readme_{name}.jpg" for name in ("opening", "results_tab", "failure", "compare")
    }

    def shot(page, name: str) -> None:
        for close in page.locator("#webgl-software-rendering button").all():  # the software-WebGL notice
            if close.is_visible():
                close.click()
        time.sleep(1.0)
        page.screenshot(path=str(out[name]), type="jpeg", quality=72)

    def wait(cond, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > deadline:
                sys.exit("error: the app did not get there in time")
            time.sleep(0.5)

    viewport = {"width": 1600, "height": 1000}
    with served_page(rec, chromium, viewport, config=AppConfig(), results=results) as (app, page):
        page.get_by_text(args.cell, exact=False).first.wait_for(timeout=300_000)
        time.sleep(6.0)  # splat fade-in, sort and software WebGL
        shot(page, "opening")
        page.get_by_text(args.cell, exact=False).first.click()
        failure = page.get_by_text(f"✗ seed {args.seed} ·", exact=False).first
        failure.scroll_into_view_if_needed()
        shot(page, "results_tab")
        failure.click()
        wait(lambda: app.record is not rec and app.record.seed == args.seed, 1800)
        app.goto(args.step)
        app.wait_idle()
        page.get_by_text("matches the log", exact=False).first.scroll_into_view_if_needed()
        time.sleep(6.0)
        shot(page, "failure")
        page.get_by_text("Compare", exact=True).click()
        wait(lambda: len(app.b_dropdown.options) > 1, 300)
        app.b_dropdown.value = next(o for o in app.b_dropdown.options if o.startswith(args.against))
        app.start(app.a_dropdown.value, app.b_dropdown.value, args.seed).join(1800)
        app.goto(args.step)
        app.wait_idle()
        page.get_by_text("head_camera_global", exact=True).last.scroll_into_view_if_needed()
        time.sleep(6.0)
        shot(page, "compare")
    for path in out.values():
        print(f"wrote {path} ({path.stat().st_size / 1e3:.0f} KB)")


if __name__ == "__main__":
    main()

"""Screenshots of the real app for the README: serve a record, open it in headless chromium, capture the page.

    .venv/bin/python scripts/readme_screenshots.py --record recordings/sample_LiftBarrier-rf_seed1000.npz

Writes docs/img/readme_rollout.png (the page at a step mid-episode) and docs/img/readme_dispatch.png (the same
step with the Dispatch tab open: each agent's grid in its own camera frame).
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
    p.add_argument("--record", type=Path, required=True)
    p.add_argument("--step", type=int, default=None, help="timeline step to show (default: the middle)")
    p.add_argument("--out-dir", type=Path, default=ROOT / "docs" / "img")
    p.add_argument("--size", default="1600x1000", help="browser viewport WxH")
    args = p.parse_args(argv)

    from scripts.headless_chromium import require_chromium, served_page
    from workbench.app.record_io import load_record
    from workbench.app.server import AppConfig

    chromium = require_chromium()
    w, h = (int(v) for v in args.size.split("x"))
    rec = load_record(args.record)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    flags = ("--disable-background-networking", "--disable-component-update")
    with served_page(rec, chromium, {"width": w, "height": h}, flags, config=AppConfig()) as (app, page):
        step = rec.num_steps // 2 if args.step is None else args.step
        app.goto(step)
        app.wait_idle()
        time.sleep(8.0)  # splat fade-in, sort and software WebGL
        for close in page.locator("button[aria-label='Close']").all():  # the software-WebGL notice
            if close.is_visible():
                close.click()
        time.sleep(1.0)
        page.screenshot(path=str(args.out_dir / "readme_rollout.png"))
        page.get_by_text("Dispatch", exact=True).click()
        time.sleep(3.0)
        page.screenshot(path=str(args.out_dir / "readme_dispatch.png"))
    print(f"wrote {args.out_dir / 'readme_rollout.png'} and {args.out_dir / 'readme_dispatch.png'}")


if __name__ == "__main__":
    main()

"""Worker processes over disjoint shares of one job (collection's and evaluation's seeds): spawned, watched,
and never left running behind a failure or an interrupt.

Each worker appends what it finishes to a file the parent can read (an episode store, episodes.jsonl), so a
killed run keeps every finished item and the parent's progress bar reads that file rather than messages.
"""

from __future__ import annotations

import multiprocessing as mp
import sys
import time
from collections.abc import Callable, Sequence

from gaudp.errors import GaudpError


def run_workers(
    job: str,
    target: Callable[..., None],
    worker_args: Sequence[tuple],
    on_poll: Callable[[], None] | None = None,
    poll_s: float = 0.5,
) -> None:
    """Run target(*args) in one spawned process per entry of `worker_args` and wait for all of them, calling
    `on_poll` every `poll_s` seconds meanwhile. A worker that exits non-zero is a one-line GaudpError naming
    `job` ("rerun to resume": what the workers finished is on disk); any that still run are killed first."""
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=target, args=args, daemon=True) for args in worker_args]
    for p in procs:
        p.start()
    try:
        while any(p.is_alive() for p in procs):
            time.sleep(poll_s)
            if on_poll is not None:
                on_poll()
        bad = [p.exitcode for p in procs if p.exitcode not in (0, None)]
        if bad:
            raise GaudpError(f"{job}: {len(bad)} worker(s) exited with codes {bad}; rerun to resume")
    finally:
        for p in procs:
            if p.is_alive():
                p.kill()
                p.join()


def episode_bar(total: int, initial: int, desc: str):
    """A tqdm bar over episodes on stderr (stdout stays for results), starting at those already done."""
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="ep", file=sys.stderr, dynamic_ncols=True)

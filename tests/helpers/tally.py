"""The tally that becomes test-artifacts/reliability.json: kill points, fault cases and bad-input cases
tried / passed, per section and job."""

from __future__ import annotations

import json
import time

from tests.helpers.paths import ARTIFACTS

ARTIFACT = ARTIFACTS / "reliability.json"


def tally(section: str, job: str, tried: int, passed: int, cases: list[str] | None = None) -> None:
    """Merge one job's counts into test-artifacts/reliability.json (atomic, under a file lock)."""
    from filelock import FileLock

    from gaudp.io import atomic_write_json

    ARTIFACT.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(str(ARTIFACT) + ".lock"):
        data = json.loads(ARTIFACT.read_text()) if ARTIFACT.exists() else {}
        entry = {"tried": int(tried), "passed": int(passed), "at": time.strftime("%Y-%m-%dT%H:%M:%S")}
        if cases is not None:
            entry["cases"] = list(cases)
        data.setdefault(section, {})[job] = entry
        totals = {}
        for sec, jobs in data.items():
            if sec.startswith("_") or not isinstance(jobs, dict):
                continue
            totals[sec] = {
                "tried": sum(j["tried"] for j in jobs.values()),
                "passed": sum(j["passed"] for j in jobs.values()),
            }
        data["_totals"] = totals
        data["_updated"] = time.strftime("%Y-%m-%dT%H:%M:%S")
        atomic_write_json(ARTIFACT, data)

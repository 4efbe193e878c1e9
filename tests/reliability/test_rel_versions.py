"""Versions: policy and reconstructor checkpoints, episode stores and record files carry a format version,
package versions and their config; one written by a NEWER format is refused with one clear line."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import torch

from gaudp.errors import GaudpError
from tests.helpers.policy import tiny_dp
from tests.helpers.records import tiny_record
from tests.helpers.store import synthetic_store
from tests.helpers.tally import tally


def _refused_as_newer(fn) -> str | None:
    try:
        fn()
    except GaudpError as e:
        msg = str(e)
        return None if "newer" in msg and "\n" not in msg else f"unclear message: {msg!r}"
    except Exception as e:  # noqa: BLE001
        return f"escaped {type(e).__name__}: {e}"
    return "loaded a newer format without complaint"


def _bump(path: Path, key: str) -> None:
    d = json.loads(path.read_text())
    d[key] = 99
    path.write_text(json.dumps(d))


def test_artefacts_carry_versions_and_newer_formats_are_refused(tmp_path: Path) -> None:
    from gaudp.config import preset
    from gaudp.data import EpisodeStore
    from gaudp.policy.checkpoint import load_policy
    from gaudp.recon.checkpoint import load_checkpoint, save_checkpoint
    from gaudp.recon.config import ReconConfig
    from gaudp.recon.model import ReconModel
    from workbench.app.record_io import load_record, save_record

    torch.set_num_threads(1)
    results: dict[str, str | None] = {}
    versions_ok = lambda pv: isinstance(pv, dict) and "torch" in pv and "numpy" in pv  # noqa: E731

    # policy checkpoint
    from gaudp.policy.checkpoint import FORMAT_VERSION as POLICY_FORMAT

    store = synthetic_store(tmp_path / "store")
    res = tiny_dp(store.path, tmp_path / "run")
    meta = json.loads((res.checkpoint / "meta.json").read_text())
    results["policy: carries version, packages, config"] = (
        None
        if (
            meta.get("format_version") == POLICY_FORMAT
            and versions_ok(meta.get("package_versions"))
            and meta.get("config")
            and meta.get("task") == "LiftBarrier-rf"
        )
        else f"meta lacks fields: {sorted(meta)}"
    )
    newer = tmp_path / "run_newer"
    shutil.copytree(tmp_path / "run", newer)
    _bump(newer / "checkpoints" / res.checkpoint.name / "meta.json", "format_version")
    results["policy: newer format refused"] = _refused_as_newer(lambda: load_policy(newer))

    # reconstructor checkpoint
    ck = save_checkpoint(tmp_path / "r.ckpt", ReconModel(preset(ReconConfig, "tiny")))
    cfg = json.loads((ck / "config.json").read_text())
    results["recon: carries version, packages, config"] = (
        None
        if (
            cfg.get("format_version") == 1
            and versions_ok(cfg.get("versions"))
            and cfg.get("model")
            and cfg.get("kind")
        )
        else f"config.json lacks fields: {sorted(cfg)}"
    )
    _bump(ck / "config.json", "format_version")
    results["recon: newer format refused"] = _refused_as_newer(lambda: load_checkpoint(ck))

    # episode store (manifest and per-episode attributes)
    man = json.loads((store.path / "store.json").read_text())
    attrs = EpisodeStore.open(store.path).episode_meta(0)
    results["store: carries version, packages, spec"] = (
        None
        if (
            man.get("format_version") == 1
            and versions_ok(man.get("package_versions"))
            and man.get("spec")
            and attrs.get("format_version") == 1
            and versions_ok(attrs.get("package_versions"))
        )
        else f"manifest/attrs lack fields: {sorted(man)} / {sorted(attrs)}"
    )
    _bump(store.path / "store.json", "format_version")
    results["store: newer format refused"] = _refused_as_newer(lambda: EpisodeStore.open(store.path))

    # record file (.npz)
    rec = save_record(tiny_record(), tmp_path / "rec.npz")
    with np.load(rec) as z:
        arrays = {k: z[k] for k in z.files}
    header = json.loads(bytes(arrays["__header__"]).decode())
    results["record: carries version, packages, task"] = (
        None
        if (header.get("version") == 1 and versions_ok(header.get("package_versions")) and header.get("task"))
        else f"header lacks fields: {sorted(header)}"
    )
    header["version"] = 99
    np.savez(
        tmp_path / "newer.npz",
        **{**arrays, "__header__": np.frombuffer(json.dumps(header).encode(), np.uint8)},
    )
    results["record: newer format refused"] = _refused_as_newer(lambda: load_record(tmp_path / "newer.npz"))

    bad = {k: v for k, v in results.items() if v is not None}
    tally("versions", "artefacts", len(results), len(results) - len(bad), sorted(results))
    assert not bad, bad

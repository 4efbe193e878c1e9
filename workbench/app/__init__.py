"""The viser workbench: replays EpisodeRecords (Gaussians, cameras, dispatched grids, action chunks).

The app never drives the simulator; a new rollout comes through a callable the CLI injects. Imports are
lazy so `serve` can bind its port (viser only) before torch and the record are loaded.
"""

from __future__ import annotations

__all__ = ["load_record", "save_record"]


def __getattr__(name: str):
    if name in __all__:
        from workbench.app import record_io

        return getattr(record_io, name)
    raise AttributeError(name)

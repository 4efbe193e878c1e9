"""Episode store (zarr), window sampler and normalizer: what the experts write and the policies read."""

from gaudp.data.normalizer import LimitsNormalizer
from gaudp.data.sampler import WindowDataset, padded_take, split_episodes, window_index
from gaudp.data.store import FORMAT_VERSION, Episode, EpisodeStore, StoreSpec, episode_name

__all__ = [
    "FORMAT_VERSION",
    "Episode",
    "EpisodeStore",
    "LimitsNormalizer",
    "StoreSpec",
    "WindowDataset",
    "episode_name",
    "padded_take",
    "split_episodes",
    "window_index",
]

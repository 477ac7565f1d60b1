"""The dataset layer: container, validation, loaders, builders and window sampling.

Numpy only at import time; Gymnasium, Minari and h5py are imported by the
functions that need them.
"""

from doctor_rl.data.dataset import Episode, EpisodeDataset
from doctor_rl.data.loaders import load, load_hdf5, load_minari
from doctor_rl.data.sampler import WindowSampler
from doctor_rl.data.validate import DatasetError, DatasetNotFoundError, validated

__all__ = [
    "DatasetError",
    "DatasetNotFoundError",
    "Episode",
    "EpisodeDataset",
    "WindowSampler",
    "load",
    "load_hdf5",
    "load_minari",
    "validated",
]

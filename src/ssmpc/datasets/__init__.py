"""Trajectories and datasets: one trajectory type, HDF5 / CSV / real-NPZ readers and writers."""

from ssmpc.datasets.decays import free_decay, free_decays
from ssmpc.datasets.incremental import IncrementalTrajectoryWriter
from ssmpc.datasets.io import (
    SCHEMA_VERSION,
    DatasetFormatError,
    atomic_path,
    read_csv,
    read_dataset_metadata,
    read_hdf5,
    read_trajectories,
    write_csv,
    write_hdf5,
    write_trajectories,
)
from ssmpc.datasets.real import load_real_data, read_real_npz, real_data_path
from ssmpc.datasets.resample import held_fraction, resample_held, resample_uniform
from ssmpc.datasets.trajectory import TIP2_CHANNELS, TIP_CHANNELS, Trajectory

__all__ = [
    "SCHEMA_VERSION",
    "DatasetFormatError",
    "IncrementalTrajectoryWriter",
    "TIP2_CHANNELS",
    "TIP_CHANNELS",
    "Trajectory",
    "atomic_path",
    "free_decay",
    "free_decays",
    "held_fraction",
    "load_real_data",
    "read_csv",
    "read_dataset_metadata",
    "read_hdf5",
    "read_real_npz",
    "real_data_path",
    "read_trajectories",
    "resample_held",
    "resample_uniform",
    "write_csv",
    "write_hdf5",
    "write_trajectories",
]

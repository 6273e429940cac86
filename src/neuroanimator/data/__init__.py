"""Datasets: simulate the teacher on its typical-use distribution and store the trajectories."""

from .dataset import Dataset, generate, load_dataset

__all__ = ["Dataset", "generate", "load_dataset"]

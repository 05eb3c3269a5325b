"""Data sets: the dataset model, the PFN-PIC / WRS-style loader and the synthetic benchmark."""

from mtcm_viz.data.pfnpic import load_split
from mtcm_viz.data.schema import Box, Dataset, Sample, Scene, Source, x_rel

__all__ = ["Box", "Dataset", "Sample", "Scene", "Source", "load_split", "x_rel"]

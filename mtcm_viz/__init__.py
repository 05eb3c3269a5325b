"""mtcm-viz: datasets, features, training, evaluation, Rerun logging and triage for MTCM."""

__version__ = "0.1.0"

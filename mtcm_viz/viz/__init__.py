"""Rerun logging: data set views, prediction recordings and their reading back."""

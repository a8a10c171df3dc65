"""Datasets and synthetic data."""

from .synthetic import synthetic_room

__all__ = ["synthetic_room"]

"""Datasets: real benchmark layouts (3DMatch / 3DLoMatch, KITTI, training lists), the
synthetic generator, and torch datasets of training pairs."""

from .kitti import KITTIOdometry, KittiPair, read_pair_list, select_pairs
from .synthetic import synth_indoor, synth_outdoor, synthetic_room
from .threedmatch import Pair, PairInfo, ThreeDMatchBenchmark
from .training import (
    TrainingPair,
    benchmark_pairs,
    fcgf_pairs,
    geotransformer_pairs,
    predator_pairs,
)

__all__ = [
    "KITTIOdometry",
    "KittiPair",
    "Pair",
    "PairInfo",
    "ThreeDMatchBenchmark",
    "TrainingPair",
    "benchmark_pairs",
    "fcgf_pairs",
    "geotransformer_pairs",
    "predator_pairs",
    "read_pair_list",
    "select_pairs",
    "synth_indoor",
    "synth_outdoor",
    "synthetic_room",
]

"""Class movability (seed 003 eq. 6): M_a = 1 − mean of p over the objects of class a."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class ClassMovability:
    """Movability of one class after a session, and how many objects it is averaged over."""

    label: str
    movability: float
    objects: int


def movability(labels: NDArray[np.str_], probability: NDArray[np.float64]) -> list[ClassMovability]:
    """Seed 003 eq. 6 for every class present, sorted by label."""
    if labels.size == 0:
        return []
    names, inverse, counts = np.unique(labels, return_inverse=True, return_counts=True)
    sums = np.bincount(inverse, weights=probability, minlength=names.size)
    return [
        ClassMovability(str(name), float(1.0 - total / count), int(count))
        for name, total, count in zip(names, sums, counts, strict=True)
    ]

"""Pigeon hierarchy of DENG (laws.md §1.1, D1) and the V slot geometry (D6), for any n.

Hierarchy positions are **1-based**, as in the paper: position 1 is the leader, 2 and 3
form rank 1, 4 and 5 rank 2, and so on (rank kappa = floor(p / 2) for p >= 2). Even
positions fly on UAV2's side of the V, odd positions on UAV3's side.

Slot offsets are expressed in the leader-heading frame of the paper: ``h`` along the leader
course and ``q`` to its right (laws.md §1.3), both horizontal and in metres. They do not
depend on the course, so the desired inter-distances d_ij are constants of the formation.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

Variant = Literal["enhanced", "original"]


def rank_of(position: int) -> int:
    """Rank kappa of hierarchy position ``position`` (1-based); 0 for the leader."""
    if position < 1:
        raise ValueError(f"hierarchy positions are 1-based, got {position}")
    return position // 2


def default_superiors(n: int, variant: Variant = "enhanced") -> list[tuple[int, ...]]:
    """Superior sets N_p of (D1) generalised to ``n`` vehicles, 1-based positions.

    Element ``p - 1`` is N_p. The 'original' baseline (Qiu 2015, D-T2) differs only in
    N_3 = {1, 2}: UAV3 also follows UAV2, which is what breaks the V's symmetry.
    """
    if n < 1:
        raise ValueError(f"need at least one vehicle, got {n}")
    sets: list[tuple[int, ...]] = []
    for p in range(1, n + 1):
        if p == 1:
            sets.append(())
        elif p == 2:
            sets.append((1,))
        elif p == 3:
            sets.append((1, 2) if variant == "original" else (1,))
        elif p == 4:
            sets.append((1, 2, 3))
        elif p % 2 == 0:  # p = 2k, k >= 3: the same-side rank-2-back, then the rank ahead
            sets.append((p - 4, p - 2, p - 1))
        else:  # p = 2k + 1, k >= 2
            sets.append((p - 4, p - 3, p - 2))
    return sets


def side_signs(literal_sides: bool = False) -> tuple[float, float]:
    """(sigma_even, sigma_odd): the sign of the q component of UAV2's and UAV3's rays.

    Recommended (laws.md D2): sigma_2 = -1, sigma_3 = +1, so UAV2 (Table II, north of the
    leader when flying east) stays on its own side. ``literal_sides`` gives eq. (3) as
    printed (sigma_2 = +1, sigma_3 = -1): the two rank-1 followers cross.
    """
    return (1.0, -1.0) if literal_sides else (-1.0, 1.0)


def slot_offsets_hq_m(n: int, spacing_m: float, angle_rad: float, literal_sides: bool = False) -> np.ndarray:
    """Slot offsets (n, 2) [m] of positions 1..n from the leader, as (along h, along q).

    Position p sits at kappa * d * (cos(theta) h + sigma_p sin(theta) q) (D6); the leader's
    row is (0, 0).
    """
    sigma_even, sigma_odd = side_signs(literal_sides)
    out = np.zeros((n, 2))
    for p in range(2, n + 1):
        kappa = rank_of(p)
        sigma = sigma_even if p % 2 == 0 else sigma_odd
        out[p - 1] = (
            kappa * spacing_m * math.cos(angle_rad),
            kappa * spacing_m * sigma * math.sin(angle_rad),
        )
    return out


def desired_distance_m(offsets_hq_m: np.ndarray, p: int, j: int) -> float:
    """d_pj [m]: horizontal distance between the slots of positions ``p`` and ``j`` (1-based)."""
    return float(np.linalg.norm(offsets_hq_m[p - 1] - offsets_hq_m[j - 1]))

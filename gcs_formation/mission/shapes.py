"""Named formations -> follower offsets from the leader, FRD in the leader's frame [m]."""

from __future__ import annotations

import math

import numpy as np

from gcs_formation.mission.schema import NamedShape


def shape_offsets_frd(shape: NamedShape, n_followers: int) -> np.ndarray:
    """Offsets (n_followers, 3) of each follower from the leader, body FRD [m].

    Followers are taken in fleet order. ``diamond`` needs exactly 3 followers.
    """
    s = shape.spacing_m
    out = np.zeros((n_followers, 3))
    if shape.name == "diamond":
        if n_followers != 3:
            raise ValueError(f"a diamond has 3 followers, the fleet has {n_followers}")
        out[:, :2] = [(-2 * s, 0.0), (-s, s), (-s, -s)]
        return out
    if shape.name == "triangle":
        first = [(-s, 0.0), (-s, s), (-s, -s)]
        for k in range(n_followers):
            rank = 1 + k // 3
            fwd, right = first[k % 3]
            out[k, :2] = (rank * fwd, rank * right)
        return out
    if shape.name == "grid":
        cols = math.ceil(math.sqrt(n_followers))
        for k in range(n_followers):
            out[k, :2] = (-(1 + k // cols) * s, (k % cols - (cols - 1) / 2) * s)
        return out
    if shape.name == "circle":
        for k in range(n_followers):
            angle = math.pi + 2 * math.pi * k / n_followers  # from behind, clockwise
            out[k, :2] = (s * math.cos(angle), s * math.sin(angle))
        return out
    for k in range(n_followers):
        rank = 1 + k // 2
        side = -1.0 if k % 2 == 0 else 1.0  # first follower on the left, as in a pigeon V
        if shape.name == "v":
            half = math.radians(shape.v_half_angle_deg)
            out[k, :2] = (-rank * s * math.cos(half), side * rank * s * math.sin(half))
        elif shape.name == "line_abreast":
            out[k, :2] = (0.0, side * rank * s)
        elif shape.name == "column":
            out[k, :2] = (-(k + 1) * s, 0.0)
    return out

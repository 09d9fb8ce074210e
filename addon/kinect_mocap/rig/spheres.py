"""Discretization, step 3: pack spheres into the character, largest first.

Medial samples are visited from the deepest to the shallowest; each one lying outside every sphere placed
so far becomes the centre of a new sphere whose radius is its distance to the surface. A KD-tree over the
samples marks, per new sphere, all samples it swallows, so the Python loop only runs once per sphere.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class SpherePacking:
    centers: np.ndarray  # (S,3) unit-cube coordinates
    radii: np.ndarray    # (S,), descending


def pack_spheres(points: np.ndarray, radii: np.ndarray) -> SpherePacking:
    points = np.asarray(points, float)
    radii = np.asarray(radii, float)
    order = np.argsort(-radii, kind="stable")
    points, radii = points[order], radii[order]
    if not len(points):
        return SpherePacking(np.empty((0, 3)), np.empty(0))
    tree = cKDTree(points)
    covered = np.zeros(len(points), bool)
    chosen = []
    i = 0
    n = len(points)
    while i < n:
        if covered[i]:
            nxt = np.flatnonzero(~covered[i:])
            if not len(nxt):
                break
            i += int(nxt[0])
        chosen.append(i)
        # strictly inside only: a sample exactly on a sphere is "outside" it, as the paper's test reads
        inside = tree.query_ball_point(points[i], radii[i] * (1 - 1e-9))
        covered[inside] = True
        covered[i] = True
        i += 1
    chosen = np.asarray(chosen, np.int64)
    return SpherePacking(points[chosen], radii[chosen])

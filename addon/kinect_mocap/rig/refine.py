"""Embedding, step 2: continuous refinement of the joint positions.

g = alpha_A g_A + sum over bones (alpha_S g_S + alpha_L g_L + alpha_O g_O):
  g_S  fit inside: samples along the bone closer than ``margin`` to the surface (or outside) are penalised
       quadratically in how far they miss the margin;
  g_L  too short: a bone shorter than 90% of its target (its rest length scaled by how long its chain
       came out in the discrete embedding);
  g_O  orientation: a bone leaving the cone of ``ORIENT_TOLERANCE_DEG`` around its rest direction;
  g_A  asymmetry: left and right bones of different lengths.
Minimised by gradient descent with step-doubling line searches, alternating the full gradient and each
joint's own part of it, for about ten rounds. The alphas are chosen by hand (as in the paper) so that a
bone poking out of the body by ``margin`` costs about as much as one 10% too short.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .distance import DistanceField
from .embed import ORIENT_TOLERANCE_DEG
from .skeleton import EmbeddingSkeleton

ALPHA = {"S": 1.0, "L": 1.0, "O": 0.5, "A": 0.5}
SAMPLES = np.linspace(0.0, 1.0, 8)


@dataclass
class Refinement:
    joints: np.ndarray
    energy_before: float
    energy_after: float
    rounds: int
    evaluations: int


class _Energy:
    def __init__(self, field: DistanceField, to_unit: np.ndarray, sk: EmbeddingSkeleton,
                 initial: np.ndarray, margin: float):
        self.field, self.R, self.sk, self.margin = field, to_unit, sk, margin
        self.edges = np.array([(p, j) for j, p in enumerate(sk.parent) if p >= 0])
        rest_vec = sk.rest[self.edges[:, 1]] - sk.rest[self.edges[:, 0]]
        rest_len = np.linalg.norm(rest_vec, axis=1)
        self.rest_dir = rest_vec / np.maximum(rest_len, 1e-12)[:, None]
        # target length: rest length times the scale its reduced chain got in the discrete embedding
        scale = np.ones(len(self.edges))
        red = sk.reduced
        for chain in red.chains[1:]:
            emb = np.linalg.norm(np.diff(initial[chain], axis=0), axis=1).sum()
            rest = np.linalg.norm(np.diff(sk.rest[chain], axis=0), axis=1).sum()
            for a, b in zip(chain[:-1], chain[1:]):
                e = np.flatnonzero(((self.edges[:, 0] == a) & (self.edges[:, 1] == b)) |
                                   ((self.edges[:, 0] == b) & (self.edges[:, 1] == a)))
                scale[e] = emb / max(rest, 1e-12)
        self.target = rest_len * scale
        child_mirror = sk.mirror[self.edges[:, 1]]
        pairs = []
        for e, (p, c) in enumerate(self.edges):
            m = np.flatnonzero((self.edges[:, 1] == child_mirror[e]))
            if len(m) and m[0] > e:
                pairs.append((e, m[0]))
        self.sym = np.array(pairs).reshape(-1, 2)
        self.cos_tol = np.cos(np.radians(ORIENT_TOLERANCE_DEG))
        self.evaluations = 0

    def __call__(self, X, want_grad=True):
        self.evaluations += 1
        E = self.edges
        a, b = X[E[:, 0]], X[E[:, 1]]
        grad = np.zeros_like(X)
        total = 0.0
        # g_S: samples along every bone at least ``margin`` deep
        t = SAMPLES
        pts = (a[:, None, :] * (1 - t)[None, :, None] + b[:, None, :] * t[None, :, None]).reshape(-1, 3)
        unit = pts @ self.R
        leaf = self.field.locate(np.clip(unit, 0, 1))
        d = self.field.evaluate(unit, leaf)
        viol = np.clip(d + self.margin, 0, None) / self.margin
        total += ALPHA["S"] * (viol ** 2).sum() / len(t)
        if want_grad:
            gd = self.field.gradient(unit, leaf) @ self.R.T                 # canonical frame
            coef = (ALPHA["S"] * 2 * viol / self.margin / len(t))[:, None] * gd
            coef = coef.reshape(len(E), len(t), 3)
            np.add.at(grad, E[:, 0], (coef * (1 - t)[None, :, None]).sum(1))
            np.add.at(grad, E[:, 1], (coef * t[None, :, None]).sum(1))
        vec = b - a
        length = np.maximum(np.linalg.norm(vec, axis=1), 1e-12)
        unit_vec = vec / length[:, None]
        # g_L: too short
        short = np.clip(0.9 * self.target - length, 0, None) / np.maximum(self.target, 1e-12)
        total += ALPHA["L"] * (short ** 2).sum()
        if want_grad:
            gl = (-ALPHA["L"] * 2 * short / np.maximum(self.target, 1e-12))[:, None] * unit_vec
            np.add.at(grad, E[:, 1], gl)
            np.add.at(grad, E[:, 0], -gl)
        # g_O: orientation outside the tolerance cone
        cos = (unit_vec * self.rest_dir).sum(1)
        off = np.clip(self.cos_tol - cos, 0, None)
        total += ALPHA["O"] * (off ** 2).sum()
        if want_grad:
            dcos = (self.rest_dir - cos[:, None] * unit_vec) / length[:, None]   # d cos / d b
            go = (-ALPHA["O"] * 2 * off)[:, None] * dcos
            np.add.at(grad, E[:, 1], go)
            np.add.at(grad, E[:, 0], -go)
        # g_A: symmetric bones of equal length
        if len(self.sym):
            l, r = self.sym[:, 0], self.sym[:, 1]
            scale = 0.5 * (self.target[l] + self.target[r])
            diff = (length[l] - length[r]) / scale
            total += ALPHA["A"] * (diff ** 2).sum()
            if want_grad:
                gl_ = (ALPHA["A"] * 2 * diff / scale)[:, None]
                for idx, sign in ((l, 1.0), (r, -1.0)):
                    g_ = sign * gl_ * unit_vec[idx]
                    np.add.at(grad, E[idx, 1], g_)
                    np.add.at(grad, E[idx, 0], -g_)
        return total, grad


def _line_search(energy, X, direction, f0, step):
    """Step doubling: grow the step while the energy keeps falling, halve it while it does not fall."""
    def f(s):
        return energy(X + s * direction, want_grad=False)[0]
    fs = f(step)
    if fs < f0:
        while True:
            f2 = f(2 * step)
            if f2 >= fs or step > 1.0:
                break
            step, fs = 2 * step, f2
        return step, fs
    for _ in range(20):
        step *= 0.5
        fs = f(step)
        if fs < f0:
            return step, fs
    return 0.0, f0


def refine_joints(field: DistanceField, to_unit: np.ndarray, sk: EmbeddingSkeleton, joints: np.ndarray,
                  margin: float | None = None, rounds: int = 10, cancel=None) -> Refinement:
    """``joints`` (S,3) in the canonical frame (canonical @ to_unit = unit-cube coordinates)."""
    margin = 2 * field.tau if margin is None else margin
    energy = _Energy(field, to_unit, sk, joints, margin)
    X = joints.copy()
    f, g = energy(X)
    f_start = f
    done = 0
    step0 = 0.25 * field.tau
    for done in range(1, rounds + 1):
        if cancel is not None and cancel():
            break
        gn = np.linalg.norm(g)
        if gn < 1e-12:
            break
        step, f_new = _line_search(energy, X, -g / gn, f, step0)
        if step > 0:
            X = X - step * g / gn
            f = f_new
        for j in range(len(X)):
            f, g = energy(X)
            gj = np.zeros_like(g)
            gj[j] = g[j]
            n = np.linalg.norm(gj)
            if n < 1e-12:
                continue
            step, f_new = _line_search(energy, X, -gj / n, f, step0)
            if step > 0:
                X = X - step * gj / n
                f = f_new
        f, g = energy(X)
    return Refinement(X, float(f_start), float(f), done, energy.evaluations)

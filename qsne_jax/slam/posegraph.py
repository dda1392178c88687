"""A 2-D pose graph with loop closures on gtsam (the SLAM Toolbox back end's role; host code).

Keyframe poses (x, y, yaw) are the variables; factors are the first keyframe's prior,
odometry/scan-match edges between consecutive keyframes and loop-closure edges between a
keyframe and an older one, each a relative pose (the later keyframe in the earlier's frame) with
diagonal standard deviations (m, m, rad). ``optimize`` runs Levenberg-Marquardt from the current
estimates and keeps its result as the new estimates. gtsam 4.3 (PyPI) is part of the optional
extra ``baselines``.
"""

from __future__ import annotations

import numpy as np

from qsne_jax.errors import import_extra


def _gtsam():
    return import_extra("gtsam", "baselines", "the SLAM pose graph")


class PoseGraph:
    def __init__(self, first_pose: np.ndarray, prior_std: tuple[float, float, float] = (1e-3, 1e-3, 1e-3)):
        g = self._g = _gtsam()
        self.graph = g.NonlinearFactorGraph()
        self.values = g.Values()
        self.graph.add(g.PriorFactorPose2(0, g.Pose2(*map(float, first_pose)), g.noiseModel.Diagonal.Sigmas(np.asarray(prior_std, float))))
        self.values.insert(0, g.Pose2(*map(float, first_pose)))
        self.n = 1
        self.loops: list[tuple[int, int]] = []

    def _edge(self, i: int, j: int, rel: np.ndarray, std) -> None:
        g = self._g
        self.graph.add(g.BetweenFactorPose2(i, j, g.Pose2(*map(float, rel)), g.noiseModel.Diagonal.Sigmas(np.asarray(std, float))))

    def add_keyframe(self, rel_from_prev: np.ndarray, std) -> int:
        """A new keyframe ``rel_from_prev`` (3,) from the last one; its first estimate composes it
        onto the last estimate. Returns its index."""
        g = self._g
        k = self.n
        self._edge(k - 1, k, rel_from_prev, std)
        self.values.insert(k, self.values.atPose2(k - 1).compose(g.Pose2(*map(float, rel_from_prev))))
        self.n += 1
        return k

    def add_loop(self, i: int, j: int, rel: np.ndarray, std) -> None:
        """Keyframe j seen from keyframe i at ``rel`` (3,) (a scan match across the loop)."""
        if not (0 <= i < self.n and 0 <= j < self.n and i != j):
            raise ValueError(f"loop {i} -> {j}: keyframes are 0..{self.n - 1}")
        self._edge(i, j, rel, std)
        self.loops.append((i, j))

    def optimize(self) -> np.ndarray:
        """Re-estimate every keyframe; returns (K, 3) poses."""
        self.values = self._g.LevenbergMarquardtOptimizer(self.graph, self.values).optimize()
        return self.poses()

    def poses(self) -> np.ndarray:
        out = np.empty((self.n, 3))
        for k in range(self.n):
            p = self.values.atPose2(k)
            out[k] = (p.x(), p.y(), p.theta())
        return out

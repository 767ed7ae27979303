"""GTSAM ``Pose3`` pose graph: odometry between-factors plus robust loop between-factors.

Nodes are keyframes (``world_T_sensor``). Odometry factors ``BetweenFactorPose3(i, i+1, i_T_j)``
carry a diagonal noise (``odom_sigmas``, rotation first as in GTSAM's tangent space): by default
the drift of KISS-ICP measured on the simulator's drives, a random walk of about 8 mm and 0.001
rad per 1 m keyframe step (relative errors over 1-40 keyframes against the ground truth;
EVALUATION.md, "Keyframe time and pose"). Loop floors are loose (0.3 m, 0.05 rad) so that a
loop after real drift, many odometry sigmas away, still pulls under the Cauchy kernel. On those
drives a loop's own error is 2-5 cm, and the previous defaults (5 cm and 0.01 rad per odometry
edge, loops floored at the same) made the optimised ATE 0.9-3.2x the odometry's; these keep it within
2 % of it (a graph this short cannot do better: the odometry is as good as a loop). Loop factors
``BetweenFactorPose3(cand, query, cand_T_query)`` carry the PnP covariance (floored by
``loop_min_sigmas``) under a robust M-estimator (Cauchy or Huber, scale ``robust_k`` in whitened
units), so one wrong loop is down-weighted instead of bending the whole trajectory (the
SC-A-LOAM choice: Cauchy(1)). The first node has a tight prior.

Two solvers on the same factors: ``optimize()`` runs Levenberg-Marquardt in batch;
``update_isam()`` feeds the factors and values added since its last call to an iSAM2 instance and
returns its current estimate (the incremental, online form).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class PoseGraphConfig:
    odom_sigmas: tuple = (0.001, 0.001, 0.001, 0.008, 0.008, 0.008)   # rad x3, m x3 per keyframe edge
    loop_min_sigmas: tuple = (0.05, 0.05, 0.05, 0.3, 0.3, 0.3)
    prior_sigmas: tuple = (1e-6,) * 6
    robust: str = "cauchy"          # cauchy | huber | none
    robust_k: float = 1.0
    lm_iterations: int = 100
    isam_relinearize_threshold: float = 0.01
    isam_extra_updates: int = 5      # LIO-SAM runs 5 more updates after a loop


def _pose3(T: np.ndarray):
    import gtsam

    T = np.asarray(T, dtype=np.float64)
    return gtsam.Pose3(gtsam.Rot3(T[:3, :3]), gtsam.Point3(*T[:3, 3]))


def _matrix(p) -> np.ndarray:
    return np.asarray(p.matrix(), dtype=np.float64)


class PoseGraph:
    """A keyframe pose graph; see the module docstring."""

    def __init__(self, config: PoseGraphConfig | None = None):
        import gtsam

        self.config = config or PoseGraphConfig()
        self.graph = gtsam.NonlinearFactorGraph()
        self.initial = gtsam.Values()
        self.loops: list[tuple[int, int]] = []
        self._new_graph = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._isam = None
        self._n = 0
        self._had_loop = False

    def __len__(self) -> int:
        return self._n

    def _add(self, factor) -> None:
        self.graph.add(factor)
        self._new_graph.add(factor)

    def add_node(self, key: int, world_T_sensor: np.ndarray) -> None:
        """Insert node ``key`` with its initial (odometry) pose; the first gets the prior."""
        import gtsam

        p = _pose3(world_T_sensor)
        self.initial.insert(key, p)
        self._new_values.insert(key, p)
        if self._n == 0:
            self._add(gtsam.PriorFactorPose3(key, p, gtsam.noiseModel.Diagonal.Sigmas(
                np.asarray(self.config.prior_sigmas, float))))
        self._n += 1

    def add_odometry(self, i: int, j: int, i_T_j: np.ndarray, sigmas=None) -> None:
        import gtsam

        s = np.asarray(sigmas if sigmas is not None else self.config.odom_sigmas, dtype=float)
        self._add(gtsam.BetweenFactorPose3(i, j, _pose3(i_T_j), gtsam.noiseModel.Diagonal.Sigmas(s)))

    def loop_noise(self, covariance: np.ndarray | None = None):
        """Gaussian from the PnP covariance (rot, trans), floored, wrapped in the robust kernel."""
        import gtsam

        floor = np.asarray(self.config.loop_min_sigmas, dtype=float)
        if covariance is None:
            cov = np.diag(floor ** 2)
        else:
            cov = 0.5 * (np.asarray(covariance, float) + np.asarray(covariance, float).T)
            w, V = np.linalg.eigh(cov)
            cov = V @ np.diag(np.maximum(w, 0.0)) @ V.T + np.diag(floor ** 2)
        base = gtsam.noiseModel.Gaussian.Covariance(cov)
        kind = self.config.robust.lower()
        if kind == "none":
            return base
        est = {"cauchy": gtsam.noiseModel.mEstimator.Cauchy,
               "huber": gtsam.noiseModel.mEstimator.Huber}[kind].Create(self.config.robust_k)
        return gtsam.noiseModel.Robust.Create(est, base)

    def add_loop(self, i: int, j: int, i_T_j: np.ndarray, covariance: np.ndarray | None = None) -> None:
        """Loop factor between keyframes ``i`` (older, candidate) and ``j`` (query)."""
        import gtsam

        self._add(gtsam.BetweenFactorPose3(i, j, _pose3(i_T_j), self.loop_noise(covariance)))
        self.loops.append((int(i), int(j)))
        self._had_loop = True

    def optimize(self, keys=None) -> list[np.ndarray]:
        """Levenberg-Marquardt in batch from the initial (odometry) values; poses of ``keys``."""
        import gtsam

        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(self.config.lm_iterations)
        result = gtsam.LevenbergMarquardtOptimizer(self.graph, self.initial, params).optimize()
        return self._poses(result, keys)

    def update_isam(self, keys=None) -> list[np.ndarray]:
        """Push the factors/values added since the last call into iSAM2; current estimate."""
        import gtsam

        if self._isam is None:
            p = gtsam.ISAM2Params()
            p.setRelinearizeThreshold(self.config.isam_relinearize_threshold)
            p.relinearizeSkip = 1
            self._isam = gtsam.ISAM2(p)
        self._isam.update(self._new_graph, self._new_values)
        if self._had_loop:
            for _ in range(self.config.isam_extra_updates):
                self._isam.update()
            self._had_loop = False
        self._new_graph = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        return self._poses(self._isam.calculateEstimate(), keys)

    def _poses(self, values, keys) -> list[np.ndarray]:
        keys = sorted(int(k) for k in self.initial.keys()) if keys is None else keys
        return [_matrix(values.atPose3(int(k))) for k in keys]


def optimize_trajectory(odometry: list[np.ndarray], loops: list[tuple[int, int, np.ndarray, np.ndarray | None]],
                        config: PoseGraphConfig | None = None, method: str = "lm") -> list[np.ndarray]:
    """Keyframe poses after adding ``loops`` = [(i, j, i_T_j, covariance|None)] to the odometry chain.

    ``method``: "lm" (batch) or "isam2" (incremental: nodes and loops fed in time order).
    """
    g = PoseGraph(config)
    odometry = [np.asarray(T, float) for T in odometry]
    by_query: dict[int, list] = {}
    for lp in loops:
        by_query.setdefault(int(max(lp[0], lp[1])), []).append(lp)
    est = None
    for k, T in enumerate(odometry):
        g.add_node(k, T)
        if k:
            g.add_odometry(k - 1, k, np.linalg.inv(odometry[k - 1]) @ T)
        for i, j, T_ij, cov in by_query.get(k, []):
            g.add_loop(i, j, T_ij, cov)
        if method == "isam2":
            est = g.update_isam()
    if method == "isam2":
        return est if est is not None else []
    return g.optimize()

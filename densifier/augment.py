"""Motion augmentation of a stop's raw sweeps before projection (paper Sec. III-B, Eq. 5).

``X_aug = P( sum_i T_motion_j(R_i) + N(0, sigma^2) )``: N sweeps are drawn from the stop's
sequence, each is moved by a pose error that a motion pattern ``j`` and non-linear odometry
perturbations produce, Gaussian noise is added to every point, and the result is projected.

What "input and target consistent" means here. The dense ground truth of a stop is the static
500-sweep image in the stop's sensor frame. At inference the network gets odometry-fused sweeps
expressed in the frame of the *newest* sweep (Eq. 4), whose own pose is exact by construction; the
older sweeps carry the odometry's error, which grows with their age. So the pose error here is a
trajectory ``dT(tau)`` with ``dT(0) = I`` at the newest sweep's start, and ``tau < 0`` for older
points: the reference frame, hence the target image, is never moved. Any change of the image frame
itself (the panorama's azimuth roll, a view's mirror) is done on the images, identically for input
and target (:func:`flip_roll`).

Time: the N drawn sweeps are laid back to back as if they were consecutive (rank k of N starts at
``(k - N + 1) * sweep_period``), and each point keeps its offset inside its sweep, so a pose error
that changes with time also bends each sweep (a deskew error), as in motion.

Parts (each switchable; all off is the identity on sweeps ``0 .. N-1``):

* ``sample``: random N of the S sweeps (else sweeps ``0 .. N-1``).
* ``motion``: one pattern ``j`` per sample from ``patterns``:
  ``"forward"`` constant-velocity error along x (and a little y, z);
  ``"turn"`` constant yaw-rate error with the translation it drags along;
  ``"bumps"`` pitch/roll/z oscillation (uneven ground);
  ``"jitter"`` independent small rigid error per sweep (the authors' released scheme, smaller).
* ``nonlinear``: acceleration jumps (a velocity step at a random time in the window) and
  sharp turns (a yaw-rate step).
* ``noise``: isotropic Gaussian point noise, ``sigma`` metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

PATTERNS = ("forward", "turn", "bumps", "jitter")


@dataclass
class AugmentConfig:
    """Switches and magnitudes of the motion augmentation (defaults used for training)."""

    n_sweeps: int = 5
    sample: bool = True
    motion: bool = True
    nonlinear: bool = True
    noise: bool = True
    flip_roll: bool = True  # image-level azimuth roll (pano) / mirror (views), input and target
    patterns: tuple = PATTERNS
    sweep_period: float = 0.1
    vel_sigma: float = 0.10           # m/s, odometry velocity error ("forward")
    yaw_rate_sigma: float = 0.04      # rad/s ("turn"), about 2.3 deg/s
    bump_amp_rad: float = 0.006       # pitch/roll amplitude ("bumps")
    bump_amp_z: float = 0.01          # m
    bump_freq: tuple = (1.0, 4.0)     # Hz
    jitter_rad: float = 0.004         # uniform +- per axis ("jitter")
    jitter_m: float = 0.01
    jump_prob: float = 0.5            # acceleration jump (velocity step), per sample
    jump_vel: float = 0.15            # m/s step
    sharp_turn_prob: float = 0.3
    sharp_turn_rate: float = 0.15     # rad/s step
    noise_sigma: float = 0.01         # m

    @classmethod
    def off(cls, n_sweeps: int = 5) -> "AugmentConfig":
        """Every part switched off: the identity on sweeps 0 .. N-1."""
        return cls(n_sweeps=n_sweeps, sample=False, motion=False, nonlinear=False, noise=False,
                   flip_roll=False)

    def with_(self, **kw) -> "AugmentConfig":
        return replace(self, **kw)

    def scaled(self, k: float) -> "AugmentConfig":
        """The pose errors (velocity, yaw rate, bumps, jitter, jumps, sharp turns) ``k`` times as
        large; the point noise and the probabilities unchanged."""
        return replace(self, **{f: getattr(self, f) * k for f in POSE_ERROR_FIELDS})


POSE_ERROR_FIELDS = ("vel_sigma", "yaw_rate_sigma", "bump_amp_rad", "bump_amp_z", "jitter_rad",
                     "jitter_m", "jump_vel", "sharp_turn_rate")
"""The magnitudes :meth:`AugmentConfig.scaled` multiplies (``--augment-scale``)."""


@dataclass
class Sweeps:
    """A stop's raw sweeps (dataset contract): points in the stop's sensor frame."""

    xyz: np.ndarray          # (M, 3) float32
    intensity: np.ndarray    # (M,) float32 raw 0..255
    sweep: np.ndarray        # (M,) int32 0..S-1
    time: np.ndarray         # (M,) float64 seconds
    reflectance: np.ndarray | None = None
    _order: dict = field(default_factory=dict, repr=False)

    @property
    def count(self) -> int:
        return int(self.sweep.max()) + 1 if len(self.sweep) else 0

    def indices(self, s: int) -> np.ndarray:
        if not self._order:
            order = np.argsort(self.sweep, kind="stable")
            bounds = np.searchsorted(self.sweep[order], np.arange(self.count + 1))
            self._order.update(order=order, bounds=bounds)
        o, b = self._order["order"], self._order["bounds"]
        return o[b[s]:b[s + 1]]


def rodrigues(rotvec: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices of (..., 3) rotation vectors (vectorised)."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    th = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    k = np.divide(rotvec, th, out=np.zeros_like(rotvec), where=th > 0)
    K = np.zeros(rotvec.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = k[..., 2], -k[..., 1], k[..., 0]
    th = th[..., None]
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * (K @ K)


def _pose_error(tau: np.ndarray, rank: np.ndarray, n: int, cfg: AugmentConfig,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Rotation vector (M, 3) and translation (M, 3) of the pose error at each point's time
    ``tau`` (<= ~0.1 s, 0 at the newest sweep's start). Zero when motion and nonlinear are off."""
    m = len(tau)
    rot = np.zeros((m, 3))
    trans = np.zeros((m, 3))
    if cfg.motion and cfg.patterns:
        j = cfg.patterns[rng.integers(len(cfg.patterns))]
        if j == "forward":
            v = rng.normal(0.0, cfg.vel_sigma) * np.array([1.0, 0.2 * rng.normal(), 0.1 * rng.normal()])
            trans += tau[:, None] * v
        elif j == "turn":
            w = rng.normal(0.0, cfg.yaw_rate_sigma)
            v = rng.normal(0.0, cfg.vel_sigma)
            rot[:, 2] += w * tau
            trans[:, 0] += v * tau
            trans[:, 1] += 0.5 * v * w * tau ** 2
        elif j == "bumps":
            f = rng.uniform(*cfg.bump_freq)
            ph = rng.uniform(0, 2 * np.pi, 3)
            amp = np.array([cfg.bump_amp_rad, cfg.bump_amp_rad, 0.0]) * rng.uniform(0.3, 1.0, 3)
            # zero at tau = 0: sin(w tau + ph) - sin(ph)
            wav = np.sin(2 * np.pi * f * tau[:, None] + ph) - np.sin(ph)
            rot += wav * amp
            trans[:, 2] += cfg.bump_amp_z * rng.uniform(0.3, 1.0) * wav[:, 2]
        elif j == "jitter":
            r = rng.uniform(-cfg.jitter_rad, cfg.jitter_rad, (n, 3))
            t = rng.uniform(-cfg.jitter_m, cfg.jitter_m, (n, 3))
            r[n - 1] = 0.0  # the newest sweep is the reference frame
            t[n - 1] = 0.0
            rot += r[rank]
            trans += t[rank]
        else:
            raise ValueError(f"unknown motion pattern {j!r}; choose from {PATTERNS}")
    if cfg.nonlinear:
        t_start = -(n - 1) * cfg.sweep_period
        if rng.random() < cfg.jump_prob:  # acceleration jump: velocity error steps at t_j
            tj = rng.uniform(t_start, 0.0)
            dv = rng.normal(0.0, cfg.jump_vel) * np.array([1.0, 0.3 * rng.normal(), 0.0])
            trans += np.minimum(tau - tj, 0.0)[:, None] * dv  # before t_j the error grows backwards
        if rng.random() < cfg.sharp_turn_prob:  # sharp turn: yaw-rate error steps at t_s
            ts = rng.uniform(t_start, 0.0)
            rot[:, 2] += np.minimum(tau - ts, 0.0) * rng.normal(0.0, cfg.sharp_turn_rate)
    return rot, trans


def augment_points(sweeps: Sweeps, cfg: AugmentConfig, rng: np.random.Generator):
    """Eq. 5 before projection: returns ``(xyz float32 (K,3), intensity (K,), reflectance or None)``
    of the drawn, perturbed and noised sweeps, in the newest drawn sweep's (= the stop's) frame."""
    S = sweeps.count
    n = min(int(cfg.n_sweeps), S)
    if n <= 0:
        raise ValueError("no sweeps to draw from")
    chosen = np.sort(rng.choice(S, n, replace=False)) if cfg.sample else np.arange(n)
    parts = [sweeps.indices(int(s)) for s in chosen]
    idx = np.concatenate(parts)
    xyz = sweeps.xyz[idx]
    inten = sweeps.intensity[idx]
    refl = None if sweeps.reflectance is None else sweeps.reflectance[idx]
    if not (cfg.motion or cfg.nonlinear or cfg.noise):
        return xyz, inten, refl
    rank = np.concatenate([np.full(len(p), k, np.int64) for k, p in enumerate(parts)])
    t = sweeps.time[idx]
    t0 = np.concatenate([np.full(len(p), sweeps.time[p].min() if len(p) else 0.0) for p in parts])
    tau = (rank - (n - 1)) * cfg.sweep_period + (t - t0)
    out = xyz.astype(np.float64)
    if cfg.motion or cfg.nonlinear:
        rot, trans = _pose_error(tau, rank, n, cfg, rng)
        R = rodrigues(rot)
        out = np.einsum("nij,nj->ni", R, out) + trans
    if cfg.noise and cfg.noise_sigma > 0:
        out = out + rng.normal(0.0, cfg.noise_sigma, out.shape)
    return out.astype(np.float32), inten, refl


def flip_roll(images: dict, mode: str, rng: np.random.Generator, enabled: bool = True) -> dict:
    """The same image-frame change for input and target: a random azimuth roll of every image
    (panorama: turning the sensor about z moves whole columns) or a random left-right mirror
    (views: a mirrored world). ``images`` maps names to (H, W) arrays."""
    if not enabled:
        return images
    if mode == "pano":
        k = int(rng.integers(next(iter(images.values())).shape[-1]))
        return {n: np.roll(a, k, axis=-1) for n, a in images.items()}
    if rng.random() < 0.5:
        return {n: np.ascontiguousarray(a[..., ::-1]) for n, a in images.items()}
    return images

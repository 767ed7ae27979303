"""The LiDAR intensity model (paper Eq. 6-8), and its fit from returns of one material seen at known
distances and incidence angles (``superlidar calibrate``).

The physics (paper Sec. III-C, after Fang et al. 2014):

* Eq. 6: ``I(R, alpha, rho) = C * eta(R) * rho * cos(alpha) / R^2`` (``C`` stands for ``I_e`` times
  the system gain; ``I`` is in Livox reflectivity counts before quantisation).
* Eq. 7: ``eta(R) = 1 - exp(-2 r_d^2 (R + d)^2 / (D^2 S_d^2))``, the near-field factor.
* Eq. 8: ``I_c = C I R^2 / (eta(R) rho cos alpha)``; :func:`compensate` solves it for the
  reflectance, ``rho_hat = I R^2 / (C eta(R) cos alpha)``, which is what the compensated image shows.

Livox quantisation (:func:`quantize_livox`): diffuse returns are ``round(I)`` clipped to 0..150;
retro-reflective surfaces (``rho > 1``) are reported in 151..255, log-compressed above the diffuse
full scale. Only ``r_d / (D S_d)`` is identifiable from intensities, so the fit holds ``D`` and
``S_d`` at their nominal values and recovers ``C``, ``r_d`` and ``d``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from superlidar.errors import InputError

DIFFUSE_MAX = 150.0     # Livox: 0..150 diffuse reflectivity
RETRO_MIN = 151.0       # 151..255 retro-reflective
RETRO_DECADES = 2.0     # raw 255 = 10^RETRO_DECADES times the diffuse full scale


@dataclass
class IntensityModel:
    """Constants of Eq. 6-7. Defaults are the simulator's sensor (documented in docs/simulator.md).

    C: gain in counts * m^2 (a rho = 1 target at normal incidence reads 143 at 10 m).
    r_d: detector radius (m); d: range offset (m); D: lens diameter (m); S_d: focal length (m).
    With these, k = 2 r_d^2 / (D^2 S_d^2) = 0.0288 / m^2 and eta(1 m) = 0.034, eta(3 m) = 0.24,
    eta(5 m) = 0.53, eta(10 m) = 0.95, eta(20 m) = 1.000: the near-field loss keeps walls a few
    metres away inside the 0..150 diffuse scale.
    """

    C: float = 15000.0
    r_d: float = 0.09e-3
    d: float = 0.10
    D: float = 25e-3
    S_d: float = 30e-3

    @property
    def k(self) -> float:
        """``2 r_d^2 / (D^2 S_d^2)`` in 1/m^2, the only combination of the optics Eq. 7 sees."""
        return 2.0 * self.r_d ** 2 / (self.D ** 2 * self.S_d ** 2)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "IntensityModel":
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: float(v) for k, v in d.items() if k in names})

    @classmethod
    def load(cls, path) -> "IntensityModel":
        import json
        try:
            return cls.from_dict(json.loads(Path(path).read_text())["model"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(f"cannot read intensity parameters {path}: {exc}") from None


def _float(x) -> np.ndarray:
    """float32 stays float32 (the simulator's batches), anything else becomes float64."""
    x = np.asarray(x)
    return x if x.dtype == np.float32 else x.astype(np.float64)


def eta(R, params: IntensityModel | None = None) -> np.ndarray:
    """Near-field factor, paper Eq. 7: ``1 - exp(-2 r_d^2 (R + d)^2 / (D^2 S_d^2))``."""
    p = params or IntensityModel()
    R = _float(R)
    return 1.0 - np.exp(-R.dtype.type(p.k) * (R + R.dtype.type(p.d)) ** 2)


def intensity_linear(R, cos_alpha, rho, params: IntensityModel | None = None) -> np.ndarray:
    """Eq. 6 before quantisation: ``C eta(R) rho cos(alpha) / R^2`` (counts, unbounded)."""
    p = params or IntensityModel()
    R = _float(R)
    f = R.dtype.type
    return f(p.C) * eta(R, p) * np.asarray(rho, R.dtype) * np.abs(np.asarray(cos_alpha, R.dtype)) \
        / np.maximum(R, f(1e-6)) ** 2


def quantize_livox(I_lin, retro) -> np.ndarray:
    """Livox reflectivity counts: diffuse ``round(I)`` in 0..150; retro-reflective hits in 151..255,
    ``151 + 104 * clip(log10(I / 150) / RETRO_DECADES, 0, 1)``."""
    I_lin = _float(I_lin)
    retro = np.broadcast_to(np.asarray(retro, dtype=bool), I_lin.shape)
    out = np.atleast_1d(np.clip(np.round(I_lin), 0.0, DIFFUSE_MAX).astype(np.float32))
    retro = np.atleast_1d(retro)
    if retro.any():
        r = np.atleast_1d(I_lin)[retro]
        frac = np.clip(np.log10(np.maximum(r, 1e-12) / DIFFUSE_MAX) / RETRO_DECADES, 0.0, 1.0)
        out[retro] = np.round(RETRO_MIN + (255.0 - RETRO_MIN) * frac)
    return out.reshape(I_lin.shape)


def raw_intensity(R, cos_alpha, rho, params: IntensityModel | None = None) -> np.ndarray:
    """Raw Livox reflectivity 0..255 of a return (Eq. 6 with Eq. 7, noise-free, quantised).

    ``rho > 1`` marks a retro-reflective surface (reported in 151..255)."""
    rho = np.asarray(rho, dtype=np.float64)
    return quantize_livox(intensity_linear(R, cos_alpha, rho, params), rho > 1.0)


def linear_from_raw(raw) -> np.ndarray:
    """Invert :func:`quantize_livox` (the centre of each count; retro counts decompressed)."""
    raw = np.asarray(raw, dtype=np.float64)
    retro = raw >= RETRO_MIN
    lin_retro = DIFFUSE_MAX * 10.0 ** ((raw - RETRO_MIN) / (255.0 - RETRO_MIN) * RETRO_DECADES)
    return np.where(retro, lin_retro, raw)


def compensate(raw, R, cos_alpha, params: IntensityModel | None = None,
               min_cos: float = 0.05) -> np.ndarray:
    """Eq. 8 solved for the surface: ``rho_hat = I R^2 / (C eta(R) cos(alpha))``.

    Returns the estimated reflectance (1.0 = white Lambertian; retro-reflectors above 1).
    ``cos_alpha`` is clamped at ``min_cos`` so grazing pixels do not explode; 0 where raw is 0."""
    p = params or IntensityModel()
    R = np.asarray(R, dtype=np.float64)
    lin = linear_from_raw(raw)
    cos_a = np.maximum(np.abs(np.asarray(cos_alpha, dtype=np.float64)), min_cos)
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = lin * R ** 2 / (p.C * eta(R, p) * cos_a)
    return np.where((R > 0) & np.isfinite(rho), rho, 0.0).astype(np.float32)


@dataclass
class FitResult:
    model: IntensityModel
    rms: float              # residual RMS (counts) over the samples used
    n_used: int
    n_total: int
    cost: float


def fit_intensity_model(R, cos_alpha, raw, rho=0.2, init: IntensityModel | None = None,
                        min_raw: float = 2.0, max_raw: float = DIFFUSE_MAX - 1.0) -> FitResult:
    """Fit ``C``, ``r_d`` and ``d`` of Eq. 6-7 by ``scipy.optimize.least_squares``.

    R, cos_alpha, raw: per-return samples of one diffuse material of reflectance ``rho`` (scalar or
    per sample). Saturated (>= ``max_raw``) and near-zero (< ``min_raw``) counts are left out, since
    clipping and quantisation bias them. Residuals are weighted by the expected noise (3 % + 0.5
    count quantisation). ``D`` and ``S_d`` stay at ``init``'s values (only r_d/(D S_d) is seen).
    """
    from scipy.optimize import least_squares

    R = np.asarray(R, np.float64).ravel()
    ca = np.abs(np.asarray(cos_alpha, np.float64).ravel())
    raw = np.asarray(raw, np.float64).ravel()
    rho = np.broadcast_to(np.asarray(rho, np.float64), R.shape)
    if not (len(R) == len(ca) == len(raw)):
        raise InputError("fit_intensity_model: R, cos_alpha and raw differ in length")
    use = (raw >= min_raw) & (raw <= max_raw) & (R > 0) & (ca > 0) & np.isfinite(R + ca + raw)
    if use.sum() < 10:
        raise InputError(f"only {int(use.sum())} usable (unsaturated, non-zero) returns to fit")
    R_u, ca_u, raw_u, rho_u = R[use], ca[use], raw[use], rho[use]
    base = init or IntensityModel()
    # initial guess: C from far samples where eta ~ 1
    far = R_u > np.percentile(R_u, 60)
    c0 = float(np.median(raw_u[far] * R_u[far] ** 2 / (rho_u[far] * ca_u[far])))

    def model(x):
        m = dataclasses.replace(base, C=x[0] * c0, r_d=x[1] * 1e-3, d=x[2])
        return intensity_linear(R_u, ca_u, rho_u, m)

    def resid(x):
        pred = model(x)
        return (raw_u - pred) / (0.03 * pred + 0.5)

    x0 = np.array([1.0, base.r_d * 1e3, base.d])
    sol = least_squares(resid, x0, bounds=([1e-3, 1e-3, -0.5], [1e3, 10.0, 2.0]), x_scale="jac")
    fitted = dataclasses.replace(base, C=float(sol.x[0] * c0), r_d=float(sol.x[1] * 1e-3), d=float(sol.x[2]))
    rms = float(np.sqrt(np.mean((raw_u - model(sol.x)) ** 2)))
    return FitResult(fitted, rms, int(use.sum()), len(R), float(sol.cost))


def estimate_normals(points: np.ndarray, window: int = 2, min_points: int = 4,
                     max_depth_jump: float = 0.3, wrap: bool = False) -> np.ndarray:
    """Per-pixel unit normals of an organised (H, W, 3) point image by local PCA (paper Sec. III-C).

    Each pixel's normal is the smallest-eigenvalue eigenvector of the covariance of the valid points
    in its (2 window + 1)^2 neighbourhood; neighbours whose range differs from the centre's by more
    than ``max_depth_jump`` (relative) are ignored. Normals point toward the sensor (n . p < 0).
    Pixels with zero points or fewer than ``min_points`` neighbours get (0, 0, 0). ``wrap`` joins the
    left and right borders (panorama). Vectorised with shifted sums (no per-pixel loop).
    """
    P = np.asarray(points, dtype=np.float64)
    H, W, _ = P.shape
    rng = np.linalg.norm(P, axis=-1)
    valid = rng > 0
    s1 = np.zeros((H, W, 3))
    s2 = np.zeros((H, W, 6))
    cnt = np.zeros((H, W))
    pad_mode = "wrap" if wrap else "constant"
    k = window
    Pp = np.pad(P, ((k, k), (k, k), (0, 0)), mode="constant")
    Rp = np.pad(rng, ((k, k), (k, k)), mode="constant")
    if wrap:
        Pp[:, :k] = np.pad(P, ((k, k), (0, 0), (0, 0)))[:, W - k:]
        Pp[:, W + k:] = np.pad(P, ((k, k), (0, 0), (0, 0)))[:, :k]
        Rp[:, :k] = np.pad(rng, ((k, k), (0, 0)))[:, W - k:]
        Rp[:, W + k:] = np.pad(rng, ((k, k), (0, 0)))[:, :k]
    del pad_mode
    for dr in range(-k, k + 1):
        for dc in range(-k, k + 1):
            q = Pp[k + dr:k + dr + H, k + dc:k + dc + W]
            qr = Rp[k + dr:k + dr + H, k + dc:k + dc + W]
            ok = (qr > 0) & valid & (np.abs(qr - rng) <= max_depth_jump * np.maximum(rng, 1e-6))
            okf = ok[..., None]
            s1 += q * okf
            x, y, z = q[..., 0], q[..., 1], q[..., 2]
            s2 += np.stack([x * x, x * y, x * z, y * y, y * z, z * z], -1) * okf
            cnt += ok
    n = np.maximum(cnt, 1)[..., None]
    mu = s1 / n
    c = s2 / n - np.stack([mu[..., 0] * mu[..., 0], mu[..., 0] * mu[..., 1], mu[..., 0] * mu[..., 2],
                           mu[..., 1] * mu[..., 1], mu[..., 1] * mu[..., 2], mu[..., 2] * mu[..., 2]], -1)
    cov = np.stack([c[..., [0, 1, 2]], c[..., [1, 3, 4]], c[..., [2, 4, 5]]], -2)
    _, vecs = np.linalg.eigh(cov)
    normal = vecs[..., :, 0]
    flip = np.einsum("hwc,hwc->hw", normal, P) > 0
    normal[flip] *= -1
    normal[(cnt < min_points) | ~valid] = 0.0
    return normal.astype(np.float32)


def incidence_cos(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """``|d . n|`` with ``d`` the unit beam direction to each point (0 where there is no normal)."""
    P = np.asarray(points, dtype=np.float64)
    rng = np.linalg.norm(P, axis=-1, keepdims=True)
    d = np.divide(P, rng, out=np.zeros_like(P), where=rng > 0)
    return np.abs(np.einsum("...c,...c->...", d, np.asarray(normals, np.float64))).astype(np.float32)


def wall_samples(scans, plane_tol: float = 0.05, min_points: int = 30):
    """(R, cos_alpha, raw) of the returns on the dominant plane of each scan (the wall).

    The plane is found by RANSAC-free least squares: take the largest connected range mode, fit a
    plane by PCA, keep points within ``plane_tol``; the incidence angle of each return comes from
    that plane's normal. This works on real sessions too (the wall is what the sensor faces)."""
    Rs, cs, raws = [], [], []
    for s in scans:
        xyz = np.asarray(s.xyz, np.float64)
        if len(xyz) < min_points:
            continue
        rng = np.linalg.norm(xyz, axis=1)
        ok = rng > 0.1
        xyz, rng, inten = xyz[ok], rng[ok], np.asarray(s.intensity, np.float64)[ok]
        # the wall is ahead: points in front within +-60 deg azimuth
        az = np.arctan2(xyz[:, 1], xyz[:, 0])
        ahead = np.abs(az) < np.deg2rad(80)
        if ahead.sum() < min_points:
            continue
        P = xyz[ahead]
        keep = np.ones(len(P), bool)
        for _ in range(3):  # iteratively re-weighted plane fit
            mu = P[keep].mean(0)
            _, _, vt = np.linalg.svd(P[keep] - mu, full_matrices=False)
            n = vt[2]
            dist = np.abs((P - mu) @ n)
            keep = dist < max(plane_tol, 3 * np.median(dist[keep]) if keep.sum() > 10 else plane_tol)
            if keep.sum() < min_points:
                break
        keep &= np.abs((P - P[keep].mean(0)) @ n) < plane_tol
        if keep.sum() < min_points:
            continue
        Pk = P[keep]
        r = np.linalg.norm(Pk, axis=1)
        Rs.append(r)
        cs.append(np.abs(Pk @ n) / r)
        raws.append(inten[ahead][keep])
    if not Rs:
        raise InputError("no wall found in the scans (need a planar target in front of the sensor)")
    return np.concatenate(Rs), np.concatenate(cs), np.concatenate(raws)


def plot_calibration(path, R, cos_alpha, raw, model: IntensityModel, rho: float) -> None:
    """Raw vs compensated intensity over distance (like the paper's supplement), atomically."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from superlidar.io.atomic import atomic_path

    if len(R) > 40_000:  # a readable scatter, and a fast one
        pick = np.random.default_rng(0).choice(len(R), 40_000, replace=False)
        R, cos_alpha, raw = R[pick], cos_alpha[pick], raw[pick]
    comp = compensate(raw, R, cos_alpha, model)
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    sc = ax[0].scatter(R, raw, c=np.degrees(np.arccos(np.clip(cos_alpha, 0, 1))), s=2, cmap="viridis")
    rr = np.linspace(max(R.min(), 0.3), R.max(), 300)
    for a in (0, 45, 75):
        ax[0].plot(rr, np.clip(intensity_linear(rr, np.cos(np.deg2rad(a)), rho, model), 0, 150),
                   "r-" if a == 0 else "r--", lw=1, label=f"Eq. 6 fit, {a} deg")
    ax[0].set(xlabel="range R (m)", ylabel="raw reflectivity (counts)", title="raw intensity")
    ax[0].legend(fontsize=8, loc="upper right")
    fig.colorbar(sc, ax=ax[0], label="incidence (deg)")
    unsat = (raw > 0) & (raw < DIFFUSE_MAX)
    ax[1].scatter(R[unsat], comp[unsat], s=2, c="tab:blue", label="compensated (Eq. 8)")
    ax[1].axhline(rho, color="k", lw=1, label=f"true reflectance {rho:g}")
    ax[1].set(xlabel="range R (m)", ylabel="estimated reflectance", title="compensated intensity",
              ylim=(0, max(2.5 * rho, float(np.percentile(comp[unsat], 99)) if unsat.any() else 1)))
    ax[1].legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)

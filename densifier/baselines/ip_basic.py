"""IP-basic (Ku, Harakeh and Waslander, "In Defense of Classical Image Processing", CRV 2018),
reimplemented from the paper's steps, with the intensity carried along.

Depth completion by morphology on the *inverted* depth (``max_depth - d`` on returns, so that a
max filter favours the nearest surface). The intensity of each output pixel is the intensity of
the input return whose depth won that pixel: every selecting step (dilation, closing, hole
filling, median) works on a float64 key ``quantised inverted depth * 2^21 + pixel index``, so the
winning depth and the pixel it came from travel together and ties go to the lower index; the final
smoothing (bilateral or Gaussian) changes the depth only. The steps' kernels and thresholds are the
paper's; the top-of-frame extrapolation (for a forward KITTI camera) is not used.

On a panorama (``wrap=True``) the image is padded circularly in azimuth before filtering and
cropped back, so the seam at +-180 deg is filled like any other column.
"""

from __future__ import annotations

import numpy as np

_IDX_BITS = 2 ** 21       # pixel index room in the key (padded images up to 2,097,152 pixels)
_Q = 1.0e4                # inverted depth quantised to 0.1 mm in the key
_EMPTY = 0.1              # the paper's validity threshold (metres, on inverted depth too)
_WRAP_PAD = 32            # columns of circular padding: more than any chain of kernel radii


def _kernels():
    import cv2

    full = {k: np.ones((k, k), np.uint8) for k in (3, 5, 7, 9)}
    cross = {k: cv2.getStructuringElement(cv2.MORPH_CROSS, (k, k)) for k in (3, 5, 7)}
    diamond5 = np.array([[0, 0, 1, 0, 0],
                         [0, 1, 1, 1, 0],
                         [1, 1, 1, 1, 1],
                         [0, 1, 1, 1, 0],
                         [0, 0, 1, 0, 0]], np.uint8)
    return full, cross, diamond5


def _encode(inv: np.ndarray) -> np.ndarray:
    """Key image of an inverted-depth image (0 stays 0 = empty)."""
    q = np.maximum(np.rint(inv.astype(np.float64) * _Q), 1.0)
    idx = np.arange(inv.size, dtype=np.float64).reshape(inv.shape)
    return np.where(inv > 0, q * _IDX_BITS + idx, 0.0)


def _inv_of(key: np.ndarray) -> np.ndarray:
    return (np.floor(key / _IDX_BITS) / _Q).astype(np.float32)


def _idx_of(key: np.ndarray) -> np.ndarray:
    return (key - np.floor(key / _IDX_BITS) * _IDX_BITS).astype(np.int64)


def _median5(key: np.ndarray, where: np.ndarray | None = None) -> np.ndarray:
    """5 x 5 median of the depths (``cv2.medianBlur`` as in the paper); each output takes the key
    of a window pixel holding the median depth, so its intensity comes along."""
    import cv2

    inv = _inv_of(key)
    med = cv2.medianBlur(inv, 5)
    h, w = key.shape
    padv = np.pad(inv, 2, mode="edge")   # medianBlur replicates the border
    win = np.lib.stride_tricks.sliding_window_view(padv, (5, 5))      # (H, W, 5, 5), no copy
    pick = (win == med[:, :, None, None]).reshape(h, w, 25).argmax(-1)  # first window pixel at the median
    rows = np.arange(h)[:, None] + pick // 5
    cols = np.arange(w)[None, :] + pick % 5
    out = np.pad(key, 2, mode="edge")[rows, cols]
    if where is not None:
        out = np.where(where, out, key)
    return out


def _fill_fast(key: np.ndarray, blur: str) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    full, _, diamond5 = _kernels()
    key = cv2.dilate(key, diamond5)                                # diamond-kernel dilation
    key = cv2.morphologyEx(key, cv2.MORPH_CLOSE, full[5])          # close small holes
    empty = _inv_of(key) < _EMPTY
    key = np.where(empty, cv2.dilate(key, full[7]), key)           # fill empty pixels
    key = _median5(key)                                            # median blur
    inv = _inv_of(key)
    if blur == "bilateral":
        inv = cv2.bilateralFilter(inv, 5, 1.5, 2.0)
    else:
        valid = inv > _EMPTY
        g = cv2.GaussianBlur(inv, (5, 5), 0)
        inv = np.where(valid, g, inv)
    return key, inv


def _fill_multiscale(key: np.ndarray, depth: np.ndarray, blur: str) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    full, cross, _ = _kernels()
    far = np.where(depth > 30.0, key, 0.0)
    med = np.where((depth > 15.0) & (depth <= 30.0), key, 0.0)
    near = np.where((depth > _EMPTY) & (depth <= 15.0), key, 0.0)
    far, med, near = cv2.dilate(far, cross[3]), cv2.dilate(med, cross[5]), cv2.dilate(near, cross[7])
    key = far.copy()                                               # far -> med -> near:
    key = np.where(med > 0, med, key)                              # nearer bins overwrite
    key = np.where(near > 0, near, key)
    key = cv2.morphologyEx(key, cv2.MORPH_CLOSE, full[5])
    key = _median5(key, where=_inv_of(key) > _EMPTY)               # median on valid pixels
    top = _top_mask(key)
    empty = (_inv_of(key) < _EMPTY) & top
    key = np.where(empty, cv2.dilate(key, full[9]), key)           # hole fill below the top
    top = _top_mask(key)
    for _ in range(6):                                             # large holes, step by step
        empty = (_inv_of(key) < _EMPTY) & top
        key = np.where(empty, cv2.dilate(key, full[5]), key)
    key = _median5(key, where=(_inv_of(key) > _EMPTY) & top)
    inv = _inv_of(key)
    valid = (inv > _EMPTY) & top
    if blur == "bilateral":
        b = cv2.bilateralFilter(inv, 5, 0.5, 2.0)
    else:
        b = cv2.GaussianBlur(inv, (5, 5), 0)
    inv = np.where(valid, b, inv)
    return key, inv


def _top_mask(key: np.ndarray) -> np.ndarray:
    """True at and below the first row holding a return in each column (sky stays empty)."""
    valid = _inv_of(key) > _EMPTY
    first = np.where(valid.any(axis=0), np.argmax(valid, axis=0), key.shape[0])
    return np.arange(key.shape[0])[:, None] >= first[None, :]


def ip_basic(intensity: np.ndarray, depth: np.ndarray, wrap: bool = False, mode: str = "fast",
             blur: str = "bilateral", max_depth: float = 100.0) -> tuple[np.ndarray, np.ndarray]:
    """Densify one (H, W) image pair with IP-basic; returns float32 ``(intensity, depth)``.

    ``intensity`` in [0, 1] and ``depth`` in metres, 0 = no return. ``mode`` "fast"
    (``fill_in_fast``) or "multiscale" (``fill_in_multiscale``); ``blur`` "bilateral" or
    "gaussian"; ``wrap=True`` for a 360 deg panorama. Pixels still empty at the end are 0.
    """
    if mode not in ("fast", "multiscale"):
        raise ValueError(f"mode must be 'fast' or 'multiscale', got {mode!r}")
    if blur not in ("bilateral", "gaussian"):
        raise ValueError(f"blur must be 'bilateral' or 'gaussian', got {blur!r}")
    inten = np.asarray(intensity, dtype=np.float32)
    dep = np.asarray(depth, dtype=np.float32)
    if inten.shape != dep.shape or dep.ndim != 2:
        raise ValueError(f"need two (H, W) images of one shape, got {inten.shape} and {dep.shape}")
    h, w = dep.shape
    pad = min(_WRAP_PAD, w) if wrap else 0
    if pad:
        inten = np.concatenate([inten[:, -pad:], inten, inten[:, :pad]], axis=1)
        dep = np.concatenate([dep[:, -pad:], dep, dep[:, :pad]], axis=1)
    if dep.size > _IDX_BITS:
        raise ValueError(f"image of {dep.size} pixels is too large for ip_basic")
    dep = np.where(dep > _EMPTY, np.minimum(dep, max_depth - 2 * _EMPTY), 0.0).astype(np.float32)
    inv = np.where(dep > _EMPTY, max_depth - dep, 0.0).astype(np.float32)
    key = _encode(inv)
    if mode == "fast":
        key, inv_s = _fill_fast(key, blur)
    else:
        key, inv_s = _fill_multiscale(key, dep, blur)
    valid = (key > 0) & (inv_s > _EMPTY)
    out_d = np.where(valid, max_depth - inv_s, 0.0).astype(np.float32)
    out_i = np.where(valid, inten.ravel()[_idx_of(key)], 0.0).astype(np.float32)
    if pad:
        out_d, out_i = out_d[:, pad:pad + w], out_i[:, pad:pad + w]
    return np.ascontiguousarray(out_i), np.ascontiguousarray(out_d)

"""Binary visual vocabulary for ORB bag-of-words (Shan et al. use DBoW3; we train our own).

Training: the 256 bits of each ORB descriptor are unpacked into a 0/1 vector and clustered with
scikit-learn's ``MiniBatchKMeans`` (flat, ``k`` words); each centroid is binarised (bit = 1 where
the cluster's mean bit > 0.5), which makes it the Hamming median of its cluster, so a word lives in
the same space as the descriptors. Inverse document frequency ``idf_w = log(N / n_w)`` (N training
images, ``n_w`` of them containing word ``w``) is measured on the training images.

Quantisation of a descriptor = its nearest word in Hamming distance, computed as
``popcount(d) + popcount(w) - 2 <d, w>`` on unpacked bits (one matrix product). A bag-of-words
vector is the tf-idf vector ``v_w = (n_w(image) / n(image)) * idf_w``, L1-normalised (DBoW's L1
scoring: ``s(a, b) = 1 - |a - b|_1 / 2 = sum_w min(a_w, b_w)`` for L1-unit non-negative vectors).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SHIPPED = Path(__file__).resolve().parents[2] / "weights" / "vocabulary_orb.npz"


def unpack(desc: np.ndarray) -> np.ndarray:
    """(N, 32) uint8 descriptors -> (N, 256) float32 bits."""
    return np.unpackbits(np.asarray(desc, dtype=np.uint8), axis=1).astype(np.float32)


@dataclass
class Vocabulary:
    """``words`` (K, 32) uint8 binary centroids and ``idf`` (K,) float32 weights."""

    words: np.ndarray
    idf: np.ndarray
    info: dict

    def __post_init__(self):
        self._bits = unpack(self.words)                  # (K, 256)
        self._pop = self._bits.sum(1)                    # (K,)

    @property
    def size(self) -> int:
        return len(self.words)

    def quantize(self, desc: np.ndarray) -> np.ndarray:
        """Nearest word (Hamming) of each descriptor, (N,) int64."""
        if len(desc) == 0:
            return np.zeros(0, np.int64)
        d = unpack(desc)
        ham = d.sum(1, keepdims=True) + self._pop[None] - 2.0 * (d @ self._bits.T)
        return np.argmin(ham, axis=1)

    def bow(self, desc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sparse L1-normalised tf-idf vector: (word ids (n,) int64 sorted, weights (n,) float32)."""
        w = self.quantize(desc)
        if len(w) == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.float32)
        ids, counts = np.unique(w, return_counts=True)
        v = counts / len(w) * self.idf[ids]
        s = v.sum()
        v = v / s if s > 0 else v
        return ids, v.astype(np.float32)

    def save(self, path: str | Path) -> None:
        from superlidar.io.atomic import save_npz

        save_npz(path, words=self.words, idf=self.idf.astype(np.float32),
                 info=np.array(json.dumps(self.info)))

    @classmethod
    def load(cls, path: str | Path | None = None) -> "Vocabulary":
        """Load a vocabulary (None = the shipped ``weights/vocabulary_orb.npz``)."""
        from superlidar.errors import InputError

        path = Path(path) if path is not None else SHIPPED
        if not path.exists():
            raise InputError(f"vocabulary file not found: {path} (train one with "
                             "apps.loop_closure.vocabulary.train_vocabulary)")
        try:
            z = np.load(path, allow_pickle=False)
            words, idf = z["words"], z["idf"]
            info = json.loads(str(z["info"])) if "info" in z else {}
        except Exception as exc:  # corrupt or not an npz
            raise InputError(f"cannot read vocabulary {path}: {exc}") from None
        if words.ndim != 2 or words.shape[1] != 32 or words.dtype != np.uint8 or idf.shape != (len(words),):
            raise InputError(f"vocabulary {path} has the wrong shape: words {words.shape} {words.dtype}, "
                             f"idf {idf.shape}; expected (K, 32) uint8 and (K,)")
        return cls(words, idf.astype(np.float32), info)


def train_vocabulary(descriptor_sets: list[np.ndarray], k: int = 1000, seed: int = 0,
                     max_descriptors: int = 200_000, info: dict | None = None) -> Vocabulary:
    """Cluster ORB descriptors of training images into ``k`` binary words and measure idf.

    ``descriptor_sets``: one (n_i, 32) uint8 array per training image.
    """
    from sklearn.cluster import MiniBatchKMeans

    sets = [np.asarray(d, np.uint8) for d in descriptor_sets if len(d)]
    if not sets:
        raise ValueError("no descriptors to train a vocabulary on")
    allx = np.concatenate(sets)
    rng = np.random.default_rng(seed)
    if len(allx) > max_descriptors:
        allx = allx[rng.choice(len(allx), max_descriptors, replace=False)]
    k = int(min(k, len(allx) // 4))
    km = MiniBatchKMeans(n_clusters=k, random_state=seed, batch_size=4096, n_init=3,
                         max_iter=100).fit(unpack(allx))
    words = np.packbits((km.cluster_centers_ > 0.5).astype(np.uint8), axis=1)
    voc = Vocabulary(words, np.ones(k, np.float32), {})
    df = np.zeros(k)
    for d in sets:
        df[np.unique(voc.quantize(d))] += 1
    idf = np.log(len(sets) / np.maximum(df, 1.0)).astype(np.float32)
    meta = {"k": k, "seed": seed, "n_images": len(sets), "n_descriptors": int(len(allx)),
            "method": "MiniBatchKMeans on unpacked ORB bits, centroids binarised at 0.5, idf=log(N/n_w)"}
    meta.update(info or {})
    return Vocabulary(words, idf, meta)

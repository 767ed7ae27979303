"""Binary visual vocabulary for ORB bag-of-words (Shan et al. use DBoW3; we train our own).

Training: the 256 bits of each ORB descriptor are unpacked into a 0/1 vector and clustered with
scikit-learn's ``MiniBatchKMeans``, hierarchically (a vocabulary tree as in DBoW: ``branching``
clusters per node, ``depth`` levels, so up to ``branching^depth`` leaf words; ``depth=1`` is flat
k-means); each centroid is binarised (bit = 1 where the cluster's mean bit > 0.5), which makes it
the Hamming median of its cluster, so a word lives in the same space as the descriptors. Inverse document frequency ``idf_w = log(N / n_w)`` (N training
images, ``n_w`` of them containing word ``w``) is measured on the training images.

Quantisation of a descriptor descends the tree: at each level the nearest child in Hamming
distance, ``popcount(d) + popcount(w) - 2 <d, w>`` on unpacked bits (vectorised over all
descriptors), so a query costs ``branching x depth`` distances per descriptor, not one per word. A bag-of-words
vector is the tf-idf vector ``v_w = (n_w(image) / n(image)) * idf_w``, L1-normalised (DBoW's L1
scoring: ``s(a, b) = 1 - |a - b|_1 / 2 = sum_w min(a_w, b_w)`` for L1-unit non-negative vectors).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from .hamming import as_words64, distance64

SHIPPED = Path(__file__).resolve().parents[2] / "weights" / "vocabulary_orb.npz"


def unpack(desc: np.ndarray) -> np.ndarray:
    """(N, 32) uint8 descriptors -> (N, 256) float32 bits."""
    return np.unpackbits(np.asarray(desc, dtype=np.uint8), axis=1).astype(np.float32)


@dataclass
class Vocabulary:
    """A vocabulary tree: ``nodes`` (M, 32) uint8 binary centroids of every tree node,
    ``children`` (M + 1, B) int32 child node ids (-1 = none; row M is the root), ``word_of``
    (M,) int32 word id of leaf nodes (-1 for inner nodes), and ``idf`` (K,) float32 per word."""

    nodes: np.ndarray
    children: np.ndarray
    word_of: np.ndarray
    idf: np.ndarray
    info: dict

    def __post_init__(self):
        self._nodes64 = as_words64(self.nodes)          # (M, 4) uint64: 256 bits per node

    @property
    def size(self) -> int:
        return len(self.idf)

    @property
    def words(self) -> np.ndarray:
        """(K, 32) leaf centroids in word order."""
        leaf = np.flatnonzero(self.word_of >= 0)
        return self.nodes[leaf[np.argsort(self.word_of[leaf])]]

    def quantize(self, desc: np.ndarray) -> np.ndarray:
        """Word id of each descriptor, (N,) int64, by descending the tree to the child of least
        Hamming distance at each level (XOR + popcount on 64-bit words; ties: the first child;
        compiled, :func:`_descend`)."""
        if len(desc) == 0:
            return np.zeros(0, np.int64)
        return _descend(as_words64(desc), self._nodes64, self.children, self.word_of)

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

        save_npz(path, nodes=self.nodes, children=self.children, word_of=self.word_of,
                 idf=self.idf.astype(np.float32), info=np.array(json.dumps(self.info)))

    @classmethod
    def load(cls, path: str | Path | None = None) -> "Vocabulary":
        """Load a vocabulary (None = the shipped ``weights/vocabulary_orb.npz``)."""
        from superlidar.errors import InputError

        path = Path(path) if path is not None else SHIPPED
        if not path.exists():
            raise InputError(f"vocabulary file not found: {path} (train one with "
                             "superlidar train vocabulary)")
        try:
            z = np.load(path, allow_pickle=False)
            nodes, children, word_of, idf = z["nodes"], z["children"], z["word_of"], z["idf"]
            info = json.loads(str(z["info"])) if "info" in z else {}
        except Exception as exc:  # corrupt, not an npz, or missing arrays
            raise InputError(f"cannot read vocabulary {path}: {type(exc).__name__}: {exc}") from None
        m = len(nodes)
        if (nodes.ndim != 2 or nodes.shape[1] != 32 or nodes.dtype != np.uint8 or children.ndim != 2
                or len(children) != m + 1 or word_of.shape != (m,) or idf.ndim != 1
                or word_of.max(initial=-1) + 1 != len(idf) or children.max(initial=-1) >= m):
            raise InputError(f"vocabulary {path} has the wrong shape: nodes {nodes.shape} {nodes.dtype}, "
                             f"children {children.shape}, words {word_of.shape}, idf {idf.shape}")
        return cls(nodes, children.astype(np.int64), word_of.astype(np.int64), idf.astype(np.float32), info)


def _binary_kmeans(x_bits: np.ndarray, k: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(binarised centroids (k', 256) float32, labels (n,)) of unpacked descriptors."""
    from sklearn.cluster import KMeans, MiniBatchKMeans

    k = int(min(k, len(x_bits)))
    if len(x_bits) > 20_000:
        km = MiniBatchKMeans(n_clusters=k, random_state=seed, batch_size=4096, n_init=1,
                             max_iter=20, max_no_improvement=3).fit(x_bits)
    else:
        km = KMeans(n_clusters=k, random_state=seed, n_init=1, max_iter=30).fit(x_bits)
    cent = (km.cluster_centers_ > 0.5).astype(np.float32)
    ham = x_bits.sum(1, keepdims=True) + cent.sum(1)[None] - 2.0 * (x_bits @ cent.T)
    return cent, np.argmin(ham, axis=1)


def train_vocabulary(descriptor_sets: list[np.ndarray], k: int = 10, depth: int = 3, seed: int = 0,
                     max_descriptors: int = 200_000, info: dict | None = None,
                     min_cluster: int | None = None) -> Vocabulary:
    """Cluster ORB descriptors of training images into a ``k``-ary tree of ``depth`` levels and
    measure idf. ``descriptor_sets``: one (n_i, 32) uint8 array per training image. A node with
    fewer than ``min_cluster`` (default ``2 k``) descriptors becomes a leaf."""
    sets = [np.asarray(d, np.uint8) for d in descriptor_sets if len(d)]
    if not sets:
        raise ValueError("no descriptors to train a vocabulary on")
    allx = np.concatenate(sets)
    rng = np.random.default_rng(seed)
    if len(allx) > max_descriptors:
        allx = allx[rng.choice(len(allx), max_descriptors, replace=False)]
    bits = unpack(allx)
    min_cluster = 2 * k if min_cluster is None else min_cluster
    nodes, children, word_of = [], {}, []

    def grow(parent: int, idx: np.ndarray, level: int):
        cent, lab = _binary_kmeans(bits[idx], k, seed + level)
        kids = []
        for c in range(len(cent)):
            member = idx[lab == c]
            if len(member) == 0:
                continue
            nid = len(nodes)
            nodes.append(cent[c])
            word_of.append(-1)
            kids.append(nid)
            if level + 1 < depth and len(member) >= min_cluster:
                grow(nid, member, level + 1)
            else:
                word_of[nid] = -2                          # leaf: numbered below
        children[parent] = kids

    grow(-1, np.arange(len(bits)), 0)
    m = len(nodes)
    word_of = np.asarray(word_of, np.int64)
    leaves = np.flatnonzero(word_of == -2)
    word_of[leaves] = np.arange(len(leaves))
    ch = np.full((m + 1, k), -1, np.int64)
    for parent, kids in children.items():
        ch[m if parent == -1 else parent, :len(kids)] = kids
    packed = np.packbits(np.asarray(nodes, np.uint8), axis=1)
    voc = Vocabulary(packed, ch, word_of, np.ones(len(leaves), np.float32), {})
    df = np.zeros(len(leaves))
    for d in sets:
        df[np.unique(voc.quantize(d))] += 1
    idf = np.log(len(sets) / np.maximum(df, 1.0)).astype(np.float32)
    meta = {"branching": k, "depth": depth, "words": int(len(leaves)), "seed": seed,
            "n_images": len(sets), "n_descriptors": int(len(allx)),
            "method": "hierarchical k-means (scikit-learn KMeans / MiniBatchKMeans above 20k) on unpacked ORB bits, centroids binarised at 0.5, "
                      "idf = log(N / n_w)"}
    meta.update(info or {})
    return Vocabulary(packed, ch, word_of, idf, meta)


@njit(cache=True, nogil=True, error_model="numpy")
def _descend(q, nodes, children, word_of):
    """The tree descent of :meth:`Vocabulary.quantize`, compiled: ``q`` (N,4) and ``nodes``
    (M,4) uint64 words, ``children`` (M+1,B) (row M the root), ``word_of`` (M,)."""
    out = np.full(q.shape[0], -1, np.int64)
    root = children.shape[0] - 1
    for i in range(q.shape[0]):
        node = root
        while True:
            best, best_d = -1, 1 << 30
            for c in range(children.shape[1]):
                ch = children[node, c]
                if ch >= 0:
                    d = distance64(q, i, nodes, ch)
                    if d < best_d:              # strict: ties keep the first child
                        best, best_d = ch, d
            if best < 0:
                break
            node = best
            if word_of[node] >= 0:
                out[i] = word_of[node]
                break
    return out

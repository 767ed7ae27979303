"""Inverted-index keyframe database for bag-of-words loop queries (Shan et al. 2021, Sec. III-B).

Each word keeps the list of (keyframe, weight) that contain it. A query visits only the lists of
its own words and accumulates DBoW's L1 score ``s(q, k) = sum_w min(q_w, k_w)`` (for L1-unit
non-negative tf-idf vectors this equals ``1 - |q - k|_1 / 2``). Keyframes closer in time to the
query than ``exclusion_s`` are skipped (Shan et al.: 50 keyframes / 30 s), and so are those of
score below ``min_score`` (their lambda_bow = 0.015). The query returns the best ``top_k``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Candidate:
    index: int       # keyframe id in the database (insertion order)
    score: float


class BowDatabase:
    """Inverted index over sparse tf-idf vectors; ``add`` then ``query``."""

    def __init__(self, vocab_size: int):
        self.vocab_size = int(vocab_size)
        self._lists_kf: list[list[int]] = [[] for _ in range(self.vocab_size)]
        self._lists_w: list[list[float]] = [[] for _ in range(self.vocab_size)]
        self._stamps: list[float] = []
        self._session: list[int] = []
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def __len__(self) -> int:
        return len(self._stamps)

    def add(self, words: np.ndarray, weights: np.ndarray, stamp: float, session: int = 0) -> int:
        """Insert a keyframe's bag of words; returns its id."""
        kf = len(self._stamps)
        for w, v in zip(np.asarray(words).tolist(), np.asarray(weights).tolist()):
            self._lists_kf[w].append(kf)
            self._lists_w[w].append(v)
            self._cache.pop(w, None)
        self._stamps.append(float(stamp))
        self._session.append(int(session))
        return kf

    def _list(self, w: int) -> tuple[np.ndarray, np.ndarray]:
        got = self._cache.get(w)
        if got is None:
            got = (np.asarray(self._lists_kf[w], np.int64), np.asarray(self._lists_w[w], np.float32))
            self._cache[w] = got
        return got

    def scores(self, words: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """L1 score of the query against every keyframe, (len(self),) float64."""
        kfs, vals = [], []
        for w, v in zip(np.asarray(words).tolist(), np.asarray(weights).tolist()):
            kf, kw = self._list(w)
            if len(kf):
                kfs.append(kf)
                vals.append(np.minimum(kw, v))
        if not kfs:
            return np.zeros(len(self))
        return np.bincount(np.concatenate(kfs), np.concatenate(vals), minlength=len(self))

    def query(self, words: np.ndarray, weights: np.ndarray, stamp: float, *, exclusion_s: float = 30.0,
              min_score: float = 0.015, top_k: int = 4, session: int | None = None,
              other_sessions_only: bool = False) -> list[Candidate]:
        """Best ``top_k`` keyframes with score >= ``min_score``, excluding those within
        ``exclusion_s`` seconds of ``stamp`` in the same session (other sessions are never
        excluded: a day bag and a night bag of one place)."""
        if not len(self):
            return []
        s = self.scores(words, weights)
        st = np.asarray(self._stamps)
        near = np.abs(st - stamp) < exclusion_s
        if session is not None:
            same = np.asarray(self._session) == session
            near = same if other_sessions_only else near & same
        s[near] = -1.0
        order = np.argsort(-s, kind="stable")[:top_k]
        return [Candidate(int(i), float(s[i])) for i in order if s[i] >= min_score]

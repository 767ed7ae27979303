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


def sequence_scores(scores: np.ndarray, previous: np.ndarray, sessions: np.ndarray) -> np.ndarray:
    """Scores of a query that also count its predecessor: ``s(q, c) + max(s(q-1, c-1), s(q-1, c+1))``.

    ``scores`` (n,): the query ``q`` against the n keyframes before it; ``previous`` (m <= n,):
    the previous keyframe of the query's session, ``q-1``, against the m keyframes before *it*;
    ``sessions`` (n,): each keyframe's session. ``c-1`` and ``c+1`` are ``c``'s neighbours in its
    own session (either may be the one that ``q-1`` saw: a place revisited in the opposite direction
    runs backwards), counted only where ``q-1`` was scored against them. A revisit is a sequence
    of places, a look-alike mostly one: the sequence-matching idea of SeqSLAM (Milford and Wyeth
    2012) and of DBoW2's temporal consistency, over two keyframes."""
    s = np.asarray(scores, np.float64)
    prev = np.asarray(previous, np.float64)
    ses = np.asarray(sessions)
    n, m = len(s), len(prev)
    best = np.zeros(n)
    c = np.arange(n)
    for d in (-1, 1):
        j = c + d
        ok = (j >= 0) & (j < m)
        ok[ok] &= ses[j[ok]] == ses[c[ok]]
        best[ok] = np.maximum(best[ok], prev[j[ok]])
    return s + best


class BowDatabase:
    """Inverted index over sparse tf-idf vectors; ``add`` then ``query``."""

    def __init__(self, vocab_size: int):
        self.vocab_size = int(vocab_size)
        self._lists_kf: list[list[int]] = [[] for _ in range(self.vocab_size)]
        self._lists_w: list[list[float]] = [[] for _ in range(self.vocab_size)]
        self._stamps: list[float] = []
        self._session: list[int] = []
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._last_scores: dict[int, np.ndarray] = {}     # session -> its last query's raw scores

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

    def ranking_scores(self, words: np.ndarray, weights: np.ndarray, session: int = 0,
                       sequence: bool = True) -> np.ndarray:
        """The query's scores against every keyframe, to rank its candidates by: with
        ``sequence``, :func:`sequence_scores` with the raw scores of this session's previous call
        (online use, each keyframe queries before it is added, makes that its predecessor)."""
        s = self.scores(words, weights)
        prev = self._last_scores.get(session)
        self._last_scores[session] = s
        return sequence_scores(s, prev, np.asarray(self._session)) if sequence and prev is not None else s

    def query(self, words: np.ndarray, weights: np.ndarray, stamp: float, *, exclusion_s: float = 30.0,
              min_score: float = 0.015, top_k: int = 4, session: int | None = None,
              other_sessions_only: bool = False, scores: np.ndarray | None = None) -> list[Candidate]:
        """Best ``top_k`` keyframes with score >= ``min_score``, excluding those within
        ``exclusion_s`` seconds of ``stamp`` in the same session (other sessions are never
        excluded: a day bag and a night bag of one place). ``scores``: the query's scores against
        every keyframe if already made (e.g. :meth:`ranking_scores`), else :meth:`scores`."""
        if not len(self):
            return []
        s = self.scores(words, weights) if scores is None else np.array(scores, np.float64)
        st = np.asarray(self._stamps)
        near = np.abs(st - stamp) < exclusion_s
        if session is not None:
            same = np.asarray(self._session) == session
            near = same if other_sessions_only else near & same
        s[near] = -1.0
        order = np.argsort(-s, kind="stable")[:top_k]
        return [Candidate(int(i), float(s[i])) for i in order if s[i] >= min_score]

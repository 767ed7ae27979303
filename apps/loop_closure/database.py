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
    """Inverted index over sparse tf-idf vectors; ``add`` then ``query``.

    The posting lists are kept as flat arrays sorted by word (``_offsets[w]:_offsets[w + 1]``
    holds word ``w``'s keyframes and weights, in insertion order), so that a query gathers the
    lists of its own words in a few numpy steps rather than one Python step per word."""

    def __init__(self, vocab_size: int):
        self.vocab_size = int(vocab_size)
        self._offsets = np.zeros(self.vocab_size + 1, np.int64)
        self._post_kf = np.zeros(0, np.int64)
        self._post_w = np.zeros(0, np.float32)
        self._stamps: list[float] = []
        self._session: list[int] = []
        self._last_scores: dict[int, np.ndarray] = {}     # session -> its last query's raw scores

    def __len__(self) -> int:
        return len(self._stamps)

    def add(self, words: np.ndarray, weights: np.ndarray, stamp: float, session: int = 0) -> int:
        """Insert a keyframe's bag of words (distinct word ids, as ``Vocabulary.bow`` gives);
        returns its id."""
        kf = len(self._stamps)
        words = np.asarray(words, np.int64)
        order = np.argsort(words, kind="stable")
        words, weights = words[order], np.asarray(weights, np.float32)[order]
        at = self._offsets[words + 1]                    # each list's end: after the earlier keyframes
        self._post_kf = np.insert(self._post_kf, at, kf)
        self._post_w = np.insert(self._post_w, at, weights)
        self._offsets[1:] += np.cumsum(np.bincount(words, minlength=self.vocab_size))
        self._stamps.append(float(stamp))
        self._session.append(int(session))
        return kf

    def scores(self, words: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """L1 score of the query against every keyframe, (len(self),) float64."""
        words = np.asarray(words, np.int64)
        start, length = self._offsets[words], self._offsets[words + 1] - self._offsets[words]
        total = int(length.sum())
        if total == 0:
            return np.zeros(len(self))
        # the postings of the query's words, word after word: start of each list + rank within it
        idx = np.arange(total) + np.repeat(start - np.cumsum(length) + length, length)
        vals = np.minimum(self._post_w[idx], np.repeat(np.asarray(weights, np.float32), length))
        return np.bincount(self._post_kf[idx], vals, minlength=len(self))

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

"""Hamming distances between 32-byte ORB descriptors.

The verification of a loop candidate needs, for every query descriptor, its nearest and second
nearest candidate descriptor (Lowe's ratio test) and, for every candidate descriptor, its nearest
query descriptor (the cross check). :func:`nearest_two` finds all three in one pass over the
query x candidate pairs, compiled by Numba (XOR and popcount on four 64-bit words per pair,
the candidates' words transposed so that four pairs share an AVX2 instruction, four query rows
at a time), without writing the distance matrix: 1.85 against 3.42 ms (median over 40 real
keyframe pairs of ~1,000 descriptors) for the previous one-pair-at-a-time kernel, the same
results (ad hoc, the 2-core EPYC, 2026-12-17, a build running beside it).
:func:`hamming_matrix` stays as the plain numpy reference.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic


def as_words64(desc: np.ndarray) -> np.ndarray:
    """(N, 32) uint8 descriptors viewed as (N, 4) uint64 words (for XOR + popcount)."""
    d = np.ascontiguousarray(desc, dtype=np.uint8)
    if d.ndim != 2 or d.shape[1] != 32:
        raise ValueError(f"ORB descriptors must be (N, 32) uint8, got {d.shape}")
    return d.view(np.uint64)


@intrinsic
def _popcount64(typingctx, x):
    """LLVM's ``ctpop`` on a uint64 (the POPCNT instruction where the CPU has one)."""
    def codegen(context, builder, signature, args):
        fn = builder.module.declare_intrinsic("llvm.ctpop", [ir.IntType(64)])
        return builder.call(fn, args)

    return types.uint64(types.uint64), codegen


@njit(cache=True, nogil=True, error_model="numpy")
def distance64(a, i, b, j):
    """Hamming distance of row ``i`` of ``a`` to row ``j`` of ``b`` ((N, 4) uint64 words;
    callable from compiled code)."""
    return np.int32(_popcount64(a[i, 0] ^ b[j, 0]) + _popcount64(a[i, 1] ^ b[j, 1])
                    + _popcount64(a[i, 2] ^ b[j, 2]) + _popcount64(a[i, 3] ^ b[j, 3]))


@njit(inline="always")
def _distance_words(x0, x1, x2, x3, b0, b1, b2, b3, j):
    """Hamming distance of the words (x0..x3) to column ``j`` of the transposed words b0..b3."""
    return np.int32(_popcount64(x0 ^ b0[j]) + _popcount64(x1 ^ b1[j])
                    + _popcount64(x2 ^ b2[j]) + _popcount64(x3 ^ b3[j]))


@njit(inline="always")
def _two_smallest(row, big):
    """(index of the first minimum, the minimum, the second smallest) of ``row`` (changes it)."""
    bd = big
    for j in range(row.size):
        bd = row[j] if row[j] < bd else bd
    bj = 0
    while row[bj] != bd:               # the lowest index at the minimum
        bj += 1
    row[bj] = big                      # the second smallest: the minimum of the others
    sd = big
    for j in range(row.size):
        sd = row[j] if row[j] < sd else sd
    return bj, bd, sd


@njit(cache=True, nogil=True, error_model="numpy")
def _nearest_two(a, bT):
    """``a`` (Na, 4) uint64 words, ``bT`` (4, Nb) the other side's words transposed. Four query
    rows at a time share each candidate's words and one update of its nearest query; the loop
    over the candidates has no data-dependent branch, so it runs in SIMD lanes; each row's two
    smallest follow in two minimum passes. Ties go to the lower index on both sides."""
    na, nb = a.shape[0], bT.shape[1]
    best = np.zeros(na, np.int64)
    d1 = np.empty(na, np.int32)
    d2 = np.empty(na, np.int32)
    col_d = np.full(nb, 1 << 30, np.int32)
    col_i = np.zeros(nb, np.int32)
    rows = np.empty((4, nb), np.int32)
    b0, b1, b2, b3 = bT[0], bT[1], bT[2], bT[3]
    big = np.int32(1 << 30)
    i = 0
    while i < na:
        if i + 4 <= na:                # four rows
            r0, r1, r2, r3 = rows[0], rows[1], rows[2], rows[3]
            p0, p1, p2, p3 = a[i, 0], a[i, 1], a[i, 2], a[i, 3]
            q0, q1, q2, q3 = a[i + 1, 0], a[i + 1, 1], a[i + 1, 2], a[i + 1, 3]
            s0, s1, s2, s3 = a[i + 2, 0], a[i + 2, 1], a[i + 2, 2], a[i + 2, 3]
            t0, t1, t2, t3 = a[i + 3, 0], a[i + 3, 1], a[i + 3, 2], a[i + 3, 3]
            for j in range(nb):
                e0 = _distance_words(p0, p1, p2, p3, b0, b1, b2, b3, j)
                e1 = _distance_words(q0, q1, q2, q3, b0, b1, b2, b3, j)
                e2 = _distance_words(s0, s1, s2, s3, b0, b1, b2, b3, j)
                e3 = _distance_words(t0, t1, t2, t3, b0, b1, b2, b3, j)
                r0[j], r1[j], r2[j], r3[j] = e0, e1, e2, e3
                m, k = e0, np.int32(i)
                if e1 < m:
                    m, k = e1, np.int32(i + 1)
                if e2 < m:
                    m, k = e2, np.int32(i + 2)
                if e3 < m:
                    m, k = e3, np.int32(i + 3)
                closer = m < col_d[j]  # strict: ties keep the lower query index
                col_i[j] = k if closer else col_i[j]
                col_d[j] = m if closer else col_d[j]
            n = 4
        else:                          # the last rows, one at a time
            r0 = rows[0]
            p0, p1, p2, p3 = a[i, 0], a[i, 1], a[i, 2], a[i, 3]
            for j in range(nb):
                e0 = _distance_words(p0, p1, p2, p3, b0, b1, b2, b3, j)
                r0[j] = e0
                closer = e0 < col_d[j]
                col_i[j] = np.int32(i) if closer else col_i[j]
                col_d[j] = e0 if closer else col_d[j]
            n = 1
        for r in range(n):
            best[i + r], d1[i + r], d2[i + r] = _two_smallest(rows[r], big)
        i += n
    return best, d1, d2, col_i.astype(np.int64)


class NearestTwo(NamedTuple):
    """Per query descriptor: ``best`` candidate index, its distance ``d1``, the second smallest
    distance ``d2`` of the row (equal to ``d1`` on a tie); per candidate: ``col_best``, its
    nearest query index. Ties go to the lower index."""

    best: np.ndarray
    d1: np.ndarray
    d2: np.ndarray
    col_best: np.ndarray


def nearest_two(desc_a: np.ndarray, desc_b: np.ndarray) -> NearestTwo:
    """Nearest and second-nearest ``desc_b`` row of each ``desc_a`` row, and the nearest
    ``desc_a`` row of each ``desc_b`` row, by Hamming distance (both (N, 32) uint8, N >= 1)."""
    a, b = as_words64(desc_a), as_words64(desc_b)
    if len(a) == 0 or len(b) == 0:
        raise ValueError("nearest_two needs at least one descriptor on each side")
    return NearestTwo(*_nearest_two(a, np.ascontiguousarray(b.T)))


def hamming_matrix(desc_a: np.ndarray, desc_b: np.ndarray, block: int = 64) -> np.ndarray:
    """(Na, Nb) uint16 Hamming distances: XOR + numpy popcount on 64-bit words, ``block`` rows
    of ``desc_a`` at a time (the plain reference of :func:`nearest_two`)."""
    a, bT = as_words64(desc_a), np.ascontiguousarray(as_words64(desc_b).T)
    D = np.empty((len(a), bT.shape[1]), np.uint16)
    for s in range(0, len(a), block):
        x = a[s:s + block]
        acc = np.bitwise_count(x[:, 0:1] ^ bT[0]).astype(np.uint16)
        for k in range(1, bT.shape[0]):
            acc += np.bitwise_count(x[:, k:k + 1] ^ bT[k])
        D[s:s + block] = acc
    return D

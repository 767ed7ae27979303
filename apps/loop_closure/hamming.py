"""Hamming distances between 32-byte ORB descriptors.

The verification of a loop candidate needs, for every query descriptor, its nearest and second
nearest candidate descriptor (Lowe's ratio test) and, for every candidate descriptor, its nearest
query descriptor (the cross check). :func:`nearest_two` finds all three in one pass over the
query x candidate pairs, compiled by Numba (XOR and the CPU's popcount on four 64-bit words per
pair), without writing the distance matrix: a median 5.8 against 16.5 ms for the numpy matrix
(:func:`hamming_matrix`) and its argmins over 40 random shapes of 800-1000 descriptors
(``python benchmarks/bench_loops.py --threads 2``, ``match_ms``; the 2-core EPYC, 2026-12-17).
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


@njit(cache=True, nogil=True, error_model="numpy")
def _nearest_two(a, bT):
    """``a`` (Na, 4) uint64 words, ``bT`` (4, Nb) the other side's words transposed, so that the
    inner loop over the candidates has no branch and runs in SIMD lanes (4 pairs per AVX2
    instruction); the row's two smallest follow in two branch-free minimum passes."""
    na, nb = a.shape[0], bT.shape[1]
    best = np.zeros(na, np.int64)
    d1 = np.empty(na, np.int32)
    d2 = np.empty(na, np.int32)
    col_d = np.full(nb, 1 << 30, np.int32)
    col_i = np.zeros(nb, np.int32)
    row = np.empty(nb, np.int32)
    b0, b1, b2, b3 = bT[0], bT[1], bT[2], bT[3]
    big = np.int32(1 << 30)
    for i in range(na):
        a0, a1, a2, a3 = a[i, 0], a[i, 1], a[i, 2], a[i, 3]
        ii = np.int32(i)
        bd = big
        for j in range(nb):
            d = np.int32(_popcount64(a0 ^ b0[j]) + _popcount64(a1 ^ b1[j])
                         + _popcount64(a2 ^ b2[j]) + _popcount64(a3 ^ b3[j]))
            row[j] = d
            closer = d < col_d[j]          # strict: ties keep the lower query index
            col_i[j] = ii if closer else col_i[j]
            col_d[j] = d if closer else col_d[j]
            bd = d if d < bd else bd
        bj = 0
        while row[bj] != bd:               # the lowest index at the minimum
            bj += 1
        row[bj] = big                      # the second smallest: the minimum of the others
        sd = big
        for j in range(nb):
            v = row[j]
            sd = v if v < sd else sd
        best[i], d1[i], d2[i] = bj, bd, sd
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

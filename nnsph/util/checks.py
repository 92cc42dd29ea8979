"""Allocation-free scans of per-particle arrays for the frame loop's health checks, compiled
without fastmath: combined, its flags may fold ``isfinite`` to True (`nnsph.util.fastmath`)."""

from __future__ import annotations

import math

from numba import njit



@njit(cache=True)
def non_finite_rows(a):
    """(rows of a [n, k] holding a NaN or inf, the first such row or -1)."""
    count, first = 0, -1
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            if not math.isfinite(a[i, j]):
                count += 1
                if first < 0:
                    first = i
                break
    return count, first


@njit(cache=True)
def all_zero(a):
    """Whether every entry of a [n, k] is exactly 0."""
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            if a[i, j] != 0.0:
                return False
    return True


@njit(cache=True)
def same_values(a, b):
    """Whether a and b [n, k] are equal entry by entry."""
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            if a[i, j] != b[i, j]:
                return False
    return True


@njit(cache=True)
def max_abs(a):
    """The largest |entry| of a [n, k] (0 for an empty array)."""
    m = 0.0
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            if abs(a[i, j]) > m:
                m = abs(a[i, j])
    return m

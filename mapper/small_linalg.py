"""Dense linear algebra on the small matrices of the compiled kernels (3x3 to 12x12), numba, without BLAS.

Why not numba's ``np.linalg`` and ``@``: they call LAPACK and BLAS, about a microsecond of overhead a call
where a 3x3 inverse's arithmetic takes tens of nanoseconds, and the edge refinement makes thousands of such
calls a frame (the homography solve's finite differences invert H for every parameter and iteration).
Written out: refinement 6.9 -> 6.5 ms a frame on the webcam orbit, tracking 3.05 -> 2.83 ms a frame at the
stations. ``tests/test_kernels.py`` checks these against numpy.
"""

from __future__ import annotations

import numpy as np

from mapper.jit import njit


@njit
def inv3(A):
    """The inverse of a 3x3 matrix by its adjugate (a singular one gives infinities, as 1/0 does)."""
    a, b, c = A[0, 0], A[0, 1], A[0, 2]
    d, e, f = A[1, 0], A[1, 1], A[1, 2]
    g, h, i = A[2, 0], A[2, 1], A[2, 2]
    co0, co1, co2 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * co0 + b * co1 + c * co2
    out = np.empty((3, 3))
    out[0, 0], out[0, 1], out[0, 2] = co0, c * h - b * i, b * f - c * e
    out[1, 0], out[1, 1], out[1, 2] = co1, a * i - c * g, c * d - a * f
    out[2, 0], out[2, 1], out[2, 2] = co2, b * g - a * h, a * e - b * d
    return out / det


@njit
def matmul(A, B):
    """A @ B for 2-D arrays."""
    n, k = A.shape
    m = B.shape[1]
    out = np.zeros((n, m))
    for i in range(n):
        for p in range(k):
            a = A[i, p]
            if a != 0.0:
                for j in range(m):
                    out[i, j] += a * B[p, j]
    return out


@njit
def gram(J, n):
    """J[:n].T @ J[:n]."""
    return matmul(J[:n].T.copy(), J[:n])


@njit
def tmatvec(J, v, n):
    """J[:n].T @ v[:n]."""
    k = J.shape[1]
    out = np.zeros(k)
    for r in range(n):
        for i in range(k):
            out[i] += J[r, i] * v[r]
    return out


@njit
def solve(A, B):
    """X with A X = B (B (n,) or (n,m)) by Gaussian elimination with partial pivoting, as LAPACK's gesv;
    a singular A gives infinities or NaN."""
    n = A.shape[0]
    M = A.copy()
    X = B.copy().reshape(n, -1)
    m = X.shape[1]
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(M[r, c]) > abs(M[p, c]):
                p = r
        if p != c:
            for j in range(n):
                M[c, j], M[p, j] = M[p, j], M[c, j]
            for j in range(m):
                X[c, j], X[p, j] = X[p, j], X[c, j]
        piv = M[c, c]
        for r in range(c + 1, n):
            f = M[r, c] / piv
            if f != 0.0:
                for j in range(c, n):
                    M[r, j] -= f * M[c, j]
                for j in range(m):
                    X[r, j] -= f * X[c, j]
    for c in range(n - 1, -1, -1):
        for j in range(m):
            s = X[c, j]
            for k in range(c + 1, n):
                s -= M[c, k] * X[k, j]
            X[c, j] = s / M[c, c]
    return X.reshape(B.shape)


@njit
def inv(A):
    """The inverse of a square matrix (``solve`` against the identity)."""
    return solve(A, np.eye(A.shape[0]))

"""The robust weight every least-squares fit here uses: Huber's, on the norm of a point's 2D residual.

A residual norm n within ``delta`` keeps weight 1, a larger one gets delta / n (its squared error then grows
only linearly), so a few wrong corners cannot drag a pose or a map. Compiled, so the pose LM's kernel calls
the same function as the bundle adjustment's numpy code.
"""

from __future__ import annotations

import numpy as np

from mapper.jit import njit


@njit
def huber_weight(norm: float, delta: float) -> float:
    return 1.0 if norm <= delta else delta / max(norm, 1e-12)


@njit
def _weights(norms, delta, out):
    for i in range(norms.shape[0]):
        out[i] = huber_weight(norms[i], delta)


def huber_weights(norms: np.ndarray, delta: float) -> np.ndarray:
    """IRLS weights of an array of residual norms (any shape)."""
    n = np.ascontiguousarray(norms, float)
    out = np.empty(n.size)
    _weights(n.ravel(), float(delta), out)
    return out.reshape(n.shape)

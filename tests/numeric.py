"""Independent numerical references shared by the tests (no ROS)."""

import numpy as np


def numeric_jacobian(f, x, eps=1e-6):
    """Central finite differences of ``f`` at ``x``: columns d f / d x_j (any output
    shape, the derivative axis last)."""
    x = np.asarray(x, dtype=float)
    cols = []
    for j in range(x.size):
        d = np.zeros_like(x)
        d[j] = eps
        cols.append((f(x + d) - f(x - d)) / (2 * eps))
    return np.stack(cols, axis=-1)

"""Central-difference Jacobians of a GTSAM factor's error, for checking analytic ones."""

from __future__ import annotations

import gtsam
import numpy as np


def numerical_jacobians(factor, values: gtsam.Values, key_dims, eps: float = 1e-6) -> list:
    """d(unwhitened error)/d(tangent) per (key, dim) of `key_dims`: dim 6 a Pose3 (retract),
    dim 5 a Cal3_S2 (retract), dim 3 a Point3, dim 1 a double."""
    out = []
    for key, dim in key_dims:
        cols = []
        for j in range(dim):
            errs = []
            for sgn in (1.0, -1.0):
                v = gtsam.Values(values)
                if dim == 6:
                    d = np.zeros(6)
                    d[j] = sgn * eps
                    v.update(key, values.atPose3(key).retract(d))
                elif dim == 5:
                    d = np.zeros(5)
                    d[j] = sgn * eps
                    v.update(key, values.atCal3_S2(key).retract(d))
                elif dim == 3:
                    d = np.zeros(3)
                    d[j] = sgn * eps
                    v.update(key, values.atPoint3(key) + d)
                else:
                    v.update(key, values.atDouble(key) + sgn * eps)
                errs.append(factor.unwhitenedError(v))
            cols.append((errs[0] - errs[1]) / (2 * eps))
        out.append(np.column_stack(cols))
    return out

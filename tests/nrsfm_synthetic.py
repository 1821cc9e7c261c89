"""A synthetic sequence in the NRSfM benchmark's ``.mat`` layout, for the study tests.

Shared by the tests of the real-motion study (``test_mocap_study``,
``test_realmotion_velocity``): a bending shape seen by a turning orthographic
camera, with ``S`` (3F, P) the 3D points and ``W`` (2F, P) their views.
"""

from __future__ import annotations

import numpy as np


def deforming_sequence(P: int, F: int, seed: int) -> dict[str, np.ndarray]:
    """S (3F, P) and W (2F, P) of a bending shape seen by a turning orthographic camera."""
    g = np.random.default_rng(seed)
    X0, D = g.standard_normal((P, 3)), g.standard_normal((P, 3))
    S, W = np.empty((3 * F, P)), np.empty((2 * F, P))
    for t in range(F):
        X = X0 + 0.5 * np.sin(0.05 * t) * D
        X -= X.mean(axis=0)
        c, s = np.cos(0.08 * t), np.sin(0.08 * t)
        R = np.array([[c, 0.0, s], [0.0, 1.0, 0.0]])
        S[3 * t : 3 * t + 3] = X.T
        W[2 * t : 2 * t + 2] = R @ X.T
    return {"S": S, "W": W}

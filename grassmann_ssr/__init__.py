"""grassmann_ssr: a NumPy reference and test-bed for Self-expressive Sequence Regularization.

Modules
-------
manifold
    Grassmann geometry on orthonormal bases (distances, principal angles,
    exp/log, kernels, means).
selfexpr
    Affinities, the SSR window operator and the streaming regularizers.
alphabeta
    A velocity-aware streaming regularizer: the alpha-beta filter on G(n, r),
    with parallel transport of its velocity and an innovation gate.
theory
    The lag and noise laws of SSR, its cascade and feedback with a model's
    memory, and the stream diagnostic.
variogram
    The truth's variogram: the lag cost of any linear filter on a truth that
    does not move at constant speed, a memory's view of it, and its fit.
frontier
    The lag–noise frontier of causal filters and the bounds it gives SSR: the
    retuning equivalence, the convex frontier and its bound B(q), the line
    fit, alpha-beta and constant-velocity Kalman filters, one outlier frame.
trajectories
    Synthetic union-of-subspace trajectories with injected drift.
toy_recurrent
    A small recurrent reconstructor whose state drifts for real.
mocap
    Real motion: the NRSfM motion-capture sequences as token frames on G(P, 3).
oracle, torch_backend, jax_backend
    The conformance kit for other backends, and the optional PyTorch and JAX
    backends.
streams, recording, verdict
    Recorded state streams read block by block in bounded memory and their
    lagged distances; a writer that records a model's states; the diagnosis
    as a verdict, a JSON record and a figure.
cli
    The ``grassmann-ssr`` command (``python -m grassmann_ssr``); imported by
    the command, not by the package.
"""

from . import (
    alphabeta,
    frontier,
    manifold,
    mocap,
    oracle,
    recording,
    selfexpr,
    streams,
    theory,
    toy_recurrent,
    trajectories,
    variogram,
    verdict,
)

__version__ = "0.2.0"
# torch_backend and jax_backend are not imported here: they need torch or jax, optional
# dependencies (``from grassmann_ssr import jax_backend`` imports it on demand).
__all__ = [
    "__version__",
    "alphabeta",
    "frontier",
    "manifold",
    "mocap",
    "oracle",
    "recording",
    "selfexpr",
    "streams",
    "theory",
    "toy_recurrent",
    "trajectories",
    "variogram",
    "verdict",
]

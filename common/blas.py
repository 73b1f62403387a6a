"""One BLAS thread per process.

The chain spreads its work over processes, one per core (render workers, the
reconstruct stage's sensor and blob workers, Dask workers). A BLAS thread pool
in each of them only competes with the others: OpenBLAS's idle threads spin,
which cost the reconstruction throughput benchmark's two workers about half
their CPU time (11.7 against 23.1 ms per 8-camera frame), and `prs-mocap run`
0.89x its CPU time (paired runs). A matrix product's last bits
also depend on how many threads share it; with one thread everywhere, a scene
and seed give the same numbers on any machine's core count, in `prs-mocap run`
and in a study's workers alike.
"""

from __future__ import annotations

import os

__all__ = ["BLAS_THREADS", "pin_blas_threads"]

BLAS_THREADS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def pin_blas_threads() -> None:
    """Set the BLAS thread variables to 1 where the user has not set them.

    BLAS reads them when numpy is first imported: called before that, it pins
    this process and its children; after, only the children. A user's own value
    is kept (a machine where a threaded BLAS pays can say so)."""
    for k in BLAS_THREADS:
        os.environ.setdefault(k, "1")

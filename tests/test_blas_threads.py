"""prs-mocap runs one BLAS thread per process unless the user says otherwise
(common/blas.py): set before numpy loads, inherited by every worker."""
from __future__ import annotations

import os
import subprocess
import sys

from prs_mocap.common.blas import BLAS_THREADS
from tests.helpers import ROOT

PROBE = "import prs_mocap.cli, os, sys; print(' '.join(os.environ[k] for k in sys.argv[1:]))"


def _probe(env: dict) -> str:
    return subprocess.run([sys.executable, "-c", PROBE, *BLAS_THREADS], cwd=ROOT, env=env, capture_output=True,
                          text=True, check=True).stdout.strip()


def test_prs_mocap_pins_one_blas_thread():
    env = {k: v for k, v in os.environ.items() if k not in BLAS_THREADS}
    assert _probe(env) == "1 1 1"


def test_a_users_blas_setting_is_kept():
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "3", "OMP_NUM_THREADS": "2"}
    env.pop("MKL_NUM_THREADS", None)
    assert _probe(env) == "2 1 3"


def test_study_workers_get_the_same_setting(monkeypatch):
    """local_cluster hands the workers this process's value, else prs-mocap's 1."""
    import dask

    from prs_mocap.studies import study
    seen = {}

    class Fake:
        def __init__(self, **kw):
            seen.update(dask.config.get("distributed.nanny.pre-spawn-environ"))

    monkeypatch.setattr("distributed.LocalCluster", Fake)
    monkeypatch.delenv("MKL_NUM_THREADS", raising=False)
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "4")
    study.local_cluster(2)
    assert seen["OPENBLAS_NUM_THREADS"] == "4" and seen["MKL_NUM_THREADS"] == "1"

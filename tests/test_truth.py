"""`prs-mocap truth` reproduces Table 1 of the paper on the ideal manipulator."""
import json
import subprocess
import sys

import numpy as np
import pytest

from prs_mocap.reports.paper_table import TABLE1


def printed_digits(x: float) -> int:
    s = repr(float(x)).rstrip("0").rstrip(".")
    return len(s.split(".")[1]) if "." in s else 0


@pytest.fixture(scope="module")
def truth():
    out = subprocess.run([sys.executable, "-m", "prs_mocap.cli", "truth", "scenes/vandriel2009.toml", "--json"],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


@pytest.mark.parametrize("key", list(TABLE1))
def test_table1_value_to_printed_digits(truth, key):
    want = np.asarray(TABLE1[key], dtype=float)
    got = np.asarray(truth[key], dtype=float)
    assert got.shape == want.shape
    for idx in np.ndindex(want.shape):
        w, g = want[idx], got[idx]
        if key == "S" and idx in ((1, 1), (2, 1)):
            # printed 71.7953 = 82.8996 x 0.86605 (sin 60 rounded); exact geometry gives 71.7931
            assert abs(g - w) < 0.003, (key, idx, g)
            continue
        # "to the printed digits": rounding the truth to the printed decimals gives the printed value
        # (unit-vector components are printed to 4 decimals even when shown as 0, 1, 0.5)
        d = 4 if key in ("s_p", "s_r") else max(printed_digits(w), 3 if key in ("A", "l") else 4)
        assert round(g, d) == pytest.approx(w, abs=0.5 * 10 ** -d), (key, idx, g, w)


def test_truth_of_as_built_differs_and_is_deterministic():
    run = lambda: subprocess.run([sys.executable, "-m", "prs_mocap.cli", "truth", "scenes/as_built.toml", "--json"],
                                 capture_output=True, text=True, check=True).stdout
    a, b = run(), run()
    assert a == b                                   # same scene and seed, same numbers
    t = json.loads(a)
    dS = np.abs(np.array(t["S"]) - np.array(TABLE1["S"])).max()
    assert 0.1 < dS < 10.0                          # 0.2-0.5 mm tolerances move the joints by ~mm


def test_truth_text_table(truth):
    out = subprocess.run([sys.executable, "-m", "prs_mocap.cli", "truth", "scenes/vandriel2009.toml"],
                         capture_output=True, text=True, check=True).stdout
    assert "A2     [-689.0900 0.0000 0.0000]" in out and "-0.0000" not in out

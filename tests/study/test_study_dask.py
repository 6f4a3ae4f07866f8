"""Study engine on dask.distributed: same results as in-process, clear errors."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("distributed")

from startrack.errors import StudyError
from startrack.study import StudyConfig, run_study


def cfg():
    return StudyConfig(scenario="acquisition", sigma_psf=[0.5, 0.8, 1.2], n_photons=[1000.0, 1e4], roi=[3, 7],
                       estimators=["cog", "cog_lut", "cog_threshold", "iwcog"], n_trials=900, block_size=300, seed=8)


def test_local_and_dask_identical(tmp_path):
    c = cfg()
    ref = run_study(c).table
    # 2-worker LocalCluster (threads: fast start-up); tasks finish in any order
    res = run_study(c, tmp_path / "d", scheduler="dask", n_workers=2, processes=False)
    assert res.complete
    for col in ref.colnames:
        if ref[col].dtype.kind == "f":
            np.testing.assert_array_equal(res.table[col], ref[col], err_msg=col)
        else:
            assert list(res.table[col]) == list(ref[col])


def test_dask_interrupted_then_resumed_locally(tmp_path):
    c = cfg()
    ref = run_study(c).table
    r1 = run_study(c, tmp_path / "m", scheduler="dask", n_workers=2, processes=False, max_tasks=5)
    assert not r1.complete
    r2 = run_study(c, tmp_path / "m")
    assert r2.complete
    np.testing.assert_array_equal(r2.table["rms_x"], ref["rms_x"])
    np.testing.assert_array_equal(r2.table["frac_offset_1"], ref["frac_offset_1"])


def test_dask_address_not_answering():
    # nothing listens on port 9 (discard) locally: a StudyError naming the address, after ~1 s
    with pytest.raises(StudyError, match="`address`.*127.0.0.1:9"):
        run_study(cfg(), scheduler="dask", address="tcp://127.0.0.1:9", connect_timeout=1.0)

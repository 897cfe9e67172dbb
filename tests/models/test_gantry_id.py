"""Gantry identification (002): LS, NARX and NOE on the nonlinear simulator."""

from annfw.models.training.gantry_id import identify, record


def test_gantry_velocity_model():
    tr, va = record(300, 1), record(300, 2)
    res = identify(tr, va, "velocity", noe_iter=15, lm_iter=60)
    assert res["LS"]["free_run"] > 95.0                 # nearly linear at small angles (002 Sec. 4)
    assert res["NARX"]["one_step"] > 98.0
    assert res["NOE"]["free_run"] >= res["NARX"]["free_run"] - 1e-9   # NOE is early-stopped on this record
    assert res["_info"]["hidden"] == 6 and len(res["_info"]["regressors"]) == 6

"""The shipped identifier and controllers load with annfw.models.model_file and keep their figures."""

from pathlib import Path

import numpy as np
import pytest

from annfw.models import datasets as ds
from annfw.models.model_file import load_model
from annfw.models.training.identifier import evaluate
from annfw.models.training.model_io import load_narx

MODELS = Path(__file__).resolve().parents[2] / "models"


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"{path.name} not trained yet")
    return path


def test_identifier_structure_and_fits():
    p = _need(MODELS / "eps_identifier_sim.json")
    m = load_model(p)
    assert m.name == "eps_identifier" and m.sample_time_s == 0.032 and m.output == "y"
    assert [(i.signal, i.lag) for i in m.inputs] == [("r", 0), ("r", 1), ("r", 2), ("y", 1), ("y", 2)]
    assert [l.activation for l in m.layers] == ["tanh", "linear"]
    assert len(m.layers[0].weights) == 5 and all(l.bias is None for l in m.layers)
    narx = load_narx(p)
    recs = ds.read_all()
    # scaling ranges are the training record's (eq. (20))
    assert narx.ranges["r"].min == pytest.approx(recs["train"].r.min())
    assert narx.ranges["y"].max == pytest.approx(recs["train"].y.max())
    fits = evaluate(narx, {n: recs[n] for n in ds.TEST_RECORDS})
    stated = m.metadata["fits_pct"]
    for n in ds.TEST_RECORDS:
        assert fits[n]["free_run"] == pytest.approx(stated[n]["free_run"], abs=1e-3)
        assert fits[n]["one_step"] == pytest.approx(stated[n]["one_step"], abs=1e-3)


@pytest.mark.parametrize("fname", ["eps_controller_6-10-1.json", "eps_controller_6-10-1_refmodel.json"])
def test_controllers_structure(fname):
    m = load_model(_need(MODELS / fname))
    assert m.sample_time_s == 0.0025 and m.output == "u"
    assert [(i.signal, i.lag) for i in m.inputs] == [("r", 1), ("r", 2), ("u", 1), ("u", 2), ("y", 1), ("y", 2)]
    assert len(m.layers[0].weights) == 10 and len(m.layers[0].weights[0]) == 6
    assert m.signals["u"].unit == "V" and m.signals["u"].max == 12.0


def test_refmodel_controller_step_figures():
    from annfw.models.closed_loop import run_scenario
    from annfw.models.training.loop import AnnController, default_params

    ctrl = AnnController(load_narx(_need(MODELS / "eps_controller_6-10-1_refmodel.json")))
    _, fig = run_scenario("step:+10", ctrl, params=default_params())
    stated = load_model(MODELS / "eps_controller_6-10-1_refmodel.json").metadata.get("figures", {})
    if "step:+10" in stated:
        for k in ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state_error_pct"):
            assert fig[k] == pytest.approx(stated["step:+10"][k], rel=1e-6, abs=1e-9)
    assert np.isfinite(fig["rise_time_s"])


def test_refmodel_controller_bit_exact_network_meets_table4():
    """The fixed-point reference of the shipped network (codegen) in the same loop."""
    from annfw.codegen.plan import plan_model
    from annfw.codegen.reference.mlp import MlpReference
    from annfw.models.closed_loop import run_scenario
    from annfw.models.training.controller import meets_table4
    from annfw.models.training.loop import default_params

    plan = plan_model(load_model(_need(MODELS / "eps_controller_6-10-1_refmodel.json")))
    ref = MlpReference(plan)

    class Fixed:
        def reset(self):
            self.st = ref.init_state(1)

        def step(self, r, y):
            ins = {s: np.array([int(round(v / plan.signals[s].lsb))]) for s, v in (("r", r), ("y", y))}
            return float(ref.step(self.st, ins)[0]) * plan.signals["u"].lsb

    fig = {sc: run_scenario(sc, Fixed(), params=default_params())[1] for sc in ("step:+10", "step:-10")}
    assert all(meets_table4(fig).values()), fig



def _firmware_steps(model):
    from annfw.hil.drive_sim import default_settle_s, drive_metrics, scenario_reference, simulate_drive
    from annfw.models.board import load_board

    board = load_board(MODELS / "eps_rack.toml")
    settle = default_settle_s(board)
    fig = {}
    for sc in ("step:+10", "step:-10"):
        ref, scen = scenario_reference(sc, board.loop_hz, settle)
        tr = simulate_drive(board.path, None if model is None else str(model), ref)
        fig[sc] = drive_metrics(tr, scen, board.loop_hz, settle)
    return board, fig


def test_refmodel_60a_controller_in_the_board_firmware():
    """The controller trained behind the 60 A foldback, in the composed firmware (``annfw sim eps``) with the
    shipped board: no fold-back collapse (the unlimited refmodel: rise 0.196 s, SSE 6 %), overshoot and
    steady-state error near Table 4; the rise stays above 0.07 s, which the 60 A limit does not allow."""
    from annfw.models.training.controller import meets_table4

    board, fig = _firmware_steps(_need(MODELS / "eps_controller_6-10-1_refmodel_60A.json"))
    assert board.current_limit_a == 60.0
    ok = meets_table4(fig)
    assert ok["overshoot<=6.3"], fig
    for f in fig.values():
        assert 0.07 < f["rise_time_s"] < 0.12 and f["settling_time_s"] < 0.25 and abs(f["steady_state_error_pct"]) < 2.0

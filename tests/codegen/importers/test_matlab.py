"""MATLAB shallow networks: the JSON of annfw_export_net.m (committed fixtures written by Octave), and the
script itself under Octave where Octave is installed."""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest

from annfw.codegen.importers import MATLAB_DIR, evaluate, import_file, read_csv
from annfw.codegen.importers.matlab_importer import from_export
from annfw.errors import InputError

from .conftest import FIXTURES, share_of_span

M = FIXTURES / "matlab"


def load(name):
    return json.loads((M / f"{name}.json").read_text())


def test_narx_delays_become_lags_and_open_equals_closed():
    cal = M / "matlab_narx_open.calibration.csv"
    op = import_file(M / "matlab_narx_open.json", calibration=cal)
    cl = import_file(M / "matlab_narx_closed.json", calibration=M / "matlab_narx_closed.calibration.csv")
    assert op["inputs"] == [{"signal": s, "lag": l} for s, l in
                            [("x0", 1), ("x1", 1), ("x0", 2), ("x1", 2), ("y0", 1), ("y1", 1), ("y0", 2), ("y1", 2)]]
    assert op["sample_time_s"] == 0.01 and op["outputs"] == ["y0", "y1"]
    assert op["layers"] == cl["layers"] and op["signals"] == cl["signals"]     # closeloop: the same network
    assert "open loop" in " ".join(op["metadata"]["notes"]) and "closed" in " ".join(cl["metadata"]["notes"])
    assert op["signals"]["y0"]["scaling"]["kind"] == "minmax"
    # free run and one step ahead differ, both from the same document
    data = read_csv(cal)
    assert np.abs(evaluate(op, data, feedback="free") - evaluate(op, data, feedback="measured")).max() > 1e-3


def test_removeconstantrows_and_ranges_from_mapminmax():
    doc = import_file(M / "matlab_fitnet.json", ranges=["x3=4:6"])
    assert list(doc["signals"]) == ["x0", "x1", "x2", "x3", "y0", "y1"]
    w = np.array(doc["layers"][0]["weights"])
    assert w.shape == (12, 4) and not w[:, 3].any()          # the constant row: zero weights
    settings = load("matlab_fitnet")["inputs"][0]["processSettings"][1]
    assert doc["signals"]["x0"]["min"] == settings["xmin"][0] and doc["signals"]["x0"]["max"] == settings["xmax"][0]
    assert doc["signals"]["x0"]["scaling"] == {"kind": "minmax", "a": -1.0, "b": 1.0}
    assert doc["metadata"]["ranges"]["y1"] == "model scaling"
    ff = import_file(M / "matlab_feedforwardnet3.json", calibration=M / "matlab_feedforwardnet3.calibration.csv")
    assert ff["signals"]["x0"]["scaling"]["kind"] == "std"
    assert [l["activation"] for l in ff["layers"]] == ["sigmoid", "relu", "tanh", "linear"]


def test_names_and_errors():
    doc = load("matlab_narx_open")
    doc["input_names"], doc["output_names"] = ["u", "v"], ["p", "q"]
    net = from_export(doc, "n.json")
    assert net.names == {"x0": "u", "x1": "v", "y0": "p", "y1": "q"}
    for edit, match in [
        (lambda d: d["layers"][0].update(transferFcn="radbas"), "transfer function 'radbas' is not supported"),
        (lambda d: d["inputs"][0]["processFcns"].__setitem__(0, "fixunknowns"), "'fixunknowns' is not supported"),
        (lambda d: d.update(format="other"), "annfw-matlab-net/1"),
        (lambda d: d["inputWeights"][0].update(weights=[[1.0]]), r"expected a 10 x 4 matrix"),
        (lambda d: d["inputWeights"][1].update(delays=[0, 1]), "feedback delays >= 1"),
    ]:
        d = load("matlab_narx_open")
        edit(d)
        with pytest.raises(InputError, match=match):
            from_export(d, "n.json")


OCTAVE = shutil.which("octave-cli") or shutil.which("octave")

SCRIPT = r"""
net = struct();
net.name = 'tiny net';
net.numInputs = 1; net.numLayers = 2;
in = struct('name', 'x', 'size', 1);
in.processFcns = {'mapstd', 'mapminmax'};
s1 = struct('name', 'mapstd', 'xmean', 3, 'xstd', 2, 'ymean', 0, 'ystd', 1);
s2 = struct('name', 'mapminmax', 'xmin', -1.5, 'xmax', 2.5, 'ymin', -1, 'ymax', 1);
in.processSettings = {s1, s2};
net.inputs = {in};
net.layers = {struct('size', 1, 'transferFcn', 'logsig'); struct('size', 1, 'transferFcn', 'purelin')};
net.IW = cell(2, 1); net.IW{1, 1} = 1.75;
net.LW = cell(2, 2); net.LW{2, 1} = -0.5;
net.b = {0.25; 1/3};
net.inputConnect = [1; 0]; net.layerConnect = [0 0; 1 0]; net.outputConnect = [0 1]; net.biasConnect = [1; 1];
net.inputWeights = cell(2, 1); net.inputWeights{1, 1} = struct('delays', 0);
net.layerWeights = cell(2, 2); net.layerWeights{2, 1} = struct('delays', 0);
o = struct('feedbackMode', 'none');
o.processFcns = {'mapminmax'};
o.processSettings = {struct('name', 'mapminmax', 'xmin', 10, 'xmax', 20, 'ymin', -1, 'ymax', 1)};
net.outputs = {[], o};
annfw_export_net(net, '{out}', struct('name', 'tiny', 'input_names', {{'u'}}, 'output_names', {{'w'}}));
X = linspace(-3, 9, 25);
Y = annfw_sim_net(net, X);
fid = fopen('{ref}', 'w'); fprintf(fid, 'u,w\n'); fprintf(fid, '%.17g,%.17g\n', [X; Y]); fclose(fid);
"""


@pytest.mark.skipif(OCTAVE is None, reason="octave is not installed (apt-get install octave)")
def test_export_script_under_octave(tmp_path):
    """annfw_export_net.m on a struct with a network's fields (scalar weights, one-element vectors, a
    mapstd + mapminmax chain, names): its JSON imports to the network Octave simulates."""
    out, ref = tmp_path / "tiny.json", tmp_path / "ref.csv"
    code = (f"addpath('{MATLAB_DIR}'); addpath('{M}');"
            + SCRIPT.replace("{out}", str(out)).replace("{ref}", str(ref)))
    r = subprocess.run([OCTAVE, "--no-gui", "--quiet", "--eval", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    doc = import_file(out, calibration=ref)
    assert doc["name"] == "tiny" and list(doc["signals"]) == ["u", "w"]
    assert doc["signals"]["u"]["scaling"]["kind"] == "std"            # mapstd then mapminmax: one affine map
    data = read_csv(ref)
    assert share_of_span(evaluate(doc, data, saturate=False), data["w"][:, None]) <= 1e-9
    # 17 significant digits: 1/3 reads back to the same double
    assert json.loads(out.read_text())["biases"][1] == [1 / 3]


def test_two_feedback_paths_are_refused():
    d = load("matlab_narx_open")
    d["layerWeights"].append({"layer": 1, "from": 2, "delays": [1], "weights": [[0.0, 0.0]] * 10})
    with pytest.raises(InputError, match="one feedback path"):
        from_export(d, "n.json")

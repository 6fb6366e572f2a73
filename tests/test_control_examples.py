"""The control examples run end to end in their --quick mode (slow: they train models)."""

import importlib.util
import json
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_feedback_linearization_example_quick(tmp_path):
    summary = _load("feedback_linearization").main(["--quick", "--out", str(tmp_path)])
    assert (tmp_path / "feedback_linearization.png").is_file()
    saved = json.loads((tmp_path / "feedback_linearization.json").read_text())
    assert set(saved["rms_tracking_error_rad"]) == {"true", "hybrid", "prior", "bbnn"}
    assert summary["rms_tracking_error_rad"]["true"] < 0.05


@pytest.mark.slow
def test_energy_swingup_example_quick(tmp_path):
    summary = _load("energy_swingup").main(["--quick", "--out", str(tmp_path)])
    assert (tmp_path / "energy_swingup_furuta.png").is_file()
    assert (tmp_path / "smmc_furuta.pt").is_file()
    true_run = summary["results"]["true model"]
    assert true_run["time_of_catch_s"] is not None and true_run["time_of_catch_s"] < 3.0


@pytest.mark.slow
def test_identify_arm_example_quick(tmp_path):
    summary = _load("identify_arm").main(["--quick", "--out", str(tmp_path)])
    assert (tmp_path / "identify_arm.png").is_file()
    assert (tmp_path / "panda_identified.urdf").is_file()
    saved = json.loads((tmp_path / "identify_arm.json").read_text())
    assert set(saved["models"]) == {"hybrid", "smmc", "bbnn", "true", "urdf_only"}
    # the least-squares start alone already finds the gears within a few percent
    assert max(summary["relative_error"]["gear"]) < 0.05

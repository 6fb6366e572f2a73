"""The paper's protocol as data (hybridsmm.protocol): the values the docs state, and every
consumer reading them from the protocol module rather than from a copy of its own."""

import dataclasses
import inspect
import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch

import hybridsmm as hs
from hybridsmm import protocol
from hybridsmm.control import evaluate_policy
from hybridsmm.control.policies import ConstantPolicy
from hybridsmm.experiments import sweep, swingup
from hybridsmm.experiments.tvlqr_grid import tvlqr_grid_search
from hybridsmm.trajopt import TrajectoryProblem

PI = math.pi
DOCS = Path(__file__).resolve().parents[1] / "docs"


def _docs_weight_table() -> dict[str, tuple[float, float, float]]:
    """The Q / R / Q_F list-table of docs/control.rst, parsed into numbers."""
    text = (DOCS / "control.rst").read_text()

    def number(cell: str) -> float:
        m = re.fullmatch(r":math:`10\^\{(-?\d+)\}(?: I)?`|(\d+(?:\.\d+)?)", cell.strip())
        assert m, f"cannot read {cell!r}"
        return 10.0 ** int(m.group(1)) if m.group(1) else float(m.group(2))

    rows = re.findall(r"\* - ``(\w+)``\n\s+- (.+)\n\s+- (.+)\n\s+- (.+)\n", text)
    return {t: (number(q), number(r), number(qf)) for t, q, r, qf in rows}


def test_task_weights_are_the_ones_the_docs_state():
    table = _docs_weight_table()
    assert set(table) == set(protocol.TABLE1_SYSTEMS)
    assert table == {"furuta": (1e-3, 1e-3, 1e3), "cartpole": (1e-2, 10.0, 1e3),
                     "acrobot": (1e-3, 1e-3, 1e3)}  # fmt: skip
    for name, (q, r, qf) in table.items():
        t = protocol.SWINGUP_TASKS[name]
        assert (t.Q, t.R, t.QF) == (q, r, qf)


def test_tasks_start_goal_and_limit():
    tasks = protocol.SWINGUP_TASKS
    assert tuple(tasks) == hs.systems.SYSTEMS
    assert tasks["cartpole"].start == (0.0, -PI, 0.0, 0.0) and tasks["cartpole"].goal == (0.0,) * 4
    assert tasks["acrobot"].goal == (PI, 0.0, 0.0, 0.0) and tasks["furuta"].goal == (0.0, PI, 0, 0)
    assert tasks["double_cartpole"].start == (0.0, PI, 0.0, 0.0, 0.0, 0.0)
    assert protocol.U_LIMIT == 200.0 and all(t.u_limit == 200.0 for t in tasks.values())
    assert (protocol.SWINGUP_HORIZON, protocol.SWINGUP_KNOTS) == (2.5, 51)
    for name, t in tasks.items():  # the task's angles are the URDF's
        assert t.angles == tuple(hs.systems.load(name).angle_mask)
        assert len(t.start) == len(t.goal) == 2 * t.nq
    with pytest.raises(dataclasses.FrozenInstanceError):
        tasks["cartpole"].Q = 1.0


def test_tvlqr_grid_is_the_papers_486_points():
    g = protocol.TVLQR_GRID
    w = [1e-3, 1e-2, 0.1, 0.5, 1.0, 10.0, 100.0, 1e3, 1e4]
    assert list(g["q"]) == w and list(g["r"]) == w
    assert list(g["qf"]) == [1.0, 10.0, 100.0, 1e3, 1e4, 1e6]
    assert len(g["q"]) * len(g["r"]) * len(g["qf"]) == 486
    assert protocol.TVLQR_GRIDS["paper"] is g and set(protocol.TVLQR_GRIDS) == {
        "paper",
        "small",
        "tiny",
    }


def test_widths_and_noise_levels():
    assert protocol.paper_widths("cartpole") == ((32,) * 3, (128,) * 3)
    assert protocol.paper_widths("double_cartpole") == ((64,) * 4, (256,) * 4)
    assert protocol.paper_widths(None) == protocol.paper_widths("furuta")
    assert protocol.paper_noise_std("furuta") == 1e-3
    assert protocol.paper_noise_std("double_cartpole") == 1e-5
    assert protocol.paper_test_size("acrobot") == 32768
    assert protocol.paper_test_size("double_cartpole") == 65536
    # the data layer still has its own copy: it must agree until it reads this one
    for name in hs.systems.SYSTEMS:
        assert hs.data.paper_noise_std(name) == protocol.paper_noise_std(name)


# ------------------------------------------------------------- consumers read the protocol
def _patched_task(monkeypatch, name, **changes):
    tasks = dict(protocol.SWINGUP_TASKS)
    tasks[name] = dataclasses.replace(tasks[name], **changes)
    monkeypatch.setattr(protocol, "SWINGUP_TASKS", tasks)


def test_swingup_problem_reads_the_protocol(monkeypatch):
    model = hs.systems.load("cartpole").true_model
    p = TrajectoryProblem.swingup(model, "cartpole")
    np.testing.assert_allclose(p.Q, 1e-2 * np.eye(4))
    np.testing.assert_allclose(p.u_upper, [200.0])
    assert (p.horizon, p.num_knots) == (2.5, 51)
    _patched_task(monkeypatch, "cartpole", Q=3.0, R=7.0, QF=5.0, u_limit=9.0, goal=(1.0, 0, 0, 0))
    monkeypatch.setattr(protocol, "SWINGUP_KNOTS", 11)
    p = TrajectoryProblem.swingup(model, "cartpole")
    np.testing.assert_allclose(p.Q, 3.0 * np.eye(4))
    np.testing.assert_allclose(p.R, [[7.0]])
    np.testing.assert_allclose(p.QF, 5.0 * np.eye(4))
    np.testing.assert_allclose(p.u_upper, [9.0])
    np.testing.assert_allclose(p.xg, [1.0, 0, 0, 0])
    assert p.num_knots == 11
    assert TrajectoryProblem.swingup(model, "cartpole", u_limit=None).u_upper[0] == np.inf


def test_systems_read_the_protocol(monkeypatch):
    _patched_task(monkeypatch, "furuta", start=(0.1, 0.2, 0.0, 0.0), u_limit=3.0)
    s = hs.systems.load("furuta")
    np.testing.assert_allclose(s.x_start.numpy(), [0.1, 0.2, 0.0, 0.0])
    assert s.u_limit == 3.0
    assert inspect.signature(hs.systems.from_urdf).parameters["u_limit"].default is (
        protocol.U_LIMIT
    )


def test_evaluation_clips_at_the_systems_limit():
    s = hs.systems.load("cartpole")
    s.u_limit = 5.0
    res = evaluate_policy(s, ConstantPolicy([300.0]), steps=3)
    assert res.u_limit == 5.0 and res.max_abs_u == 5.0 and res.clipped_fraction == 1.0
    assert evaluate_policy(s, ConstantPolicy([300.0]), steps=3, u_limit=None).max_abs_u == 300.0


def test_experiments_and_builders_read_the_protocol():
    assert swingup.GRIDS is protocol.TVLQR_GRIDS
    assert swingup.SWINGUP_SYSTEMS == protocol.TABLE1_SYSTEMS
    defaults = inspect.signature(tvlqr_grid_search).parameters
    for axis in ("q", "r", "qf"):
        assert defaults[f"{axis}_values"].default is protocol.TVLQR_GRID[axis]
    assert hs.paper_widths is protocol.paper_widths
    assert hs.control.SWING_UP_PRESETS is protocol.SWING_UP_PRESETS
    bbnn = hs.build_model("bbnn", hs.systems.load("cartpole"))
    linear = [m for m in bbnn.modules() if isinstance(m, torch.nn.Linear)]
    assert [m.out_features for m in linear[:-1]] == list(protocol.paper_widths("cartpole")[1])


def _sections(study, kind):
    return [c.params for c in study.cells if c.kind == kind]


def test_table1_preset_lists_the_protocols_cells():
    study = sweep.load_study("table1")
    gen = _sections(study, "generalization")
    swing = _sections(study, "swingup")
    seeds = set(range(protocol.TABLE1_SEEDS))
    main = [p for p in gen if p["n_train"] == protocol.TABLE1_N_TRAIN]
    large = [p for p in gen if p["n_train"] == protocol.TABLE1_BBNN_LARGE_N_TRAIN]
    assert len(main) + len(large) == len(gen)
    assert {(p["system"], p["model"]) for p in main} == {
        (s, m) for s in protocol.TABLE1_SYSTEMS for m in ("smmc", "bbnn")
    }
    assert {(p["system"], p["model"]) for p in large} == {("cartpole", "bbnn")}
    assert {p["seed"] for p in gen} == seeds and {p["epochs"] for p in gen} == {2000}
    true = [p for p in swing if p["model"] == "true"]
    assert {p["system"] for p in true} == set(protocol.TABLE1_SYSTEMS) and len(true) == 3
    assert {p["grid"] for p in swing} == {"paper"}
    learned = [(p["system"], p["model"], p["n_train"], p["seed"]) for p in swing if p not in true]
    assert sorted(learned) == sorted(
        (p["system"], p["model"], p["n_train"], p["seed"]) for p in gen
    )
    # the reduced preset is the same table with fewer epochs
    reduced = sweep.load_study("table1_reduced")
    key = lambda c: (c.kind, *(c.params.get(k) for k in ("system", "model", "n_train", "seed")))  # noqa: E731
    assert sorted(map(key, reduced.cells)) == sorted(map(key, study.cells))


def test_table1_cli_options_edit_the_preset(monkeypatch):
    from hybridsmm import cli
    from hybridsmm.experiments import report

    seen = {}
    monkeypatch.setattr(sweep, "run_study", lambda study, *a, **k: seen.setdefault("s", study))
    monkeypatch.setattr(report, "load_records", lambda *a, **k: [])
    monkeypatch.setattr(report, "swingup_table", lambda records: {})
    monkeypatch.setattr(report, "table1_markdown", lambda table: "")
    argv = ["table1", "--systems", "cartpole", "--seeds", "2", "--n-train", "1024"]
    assert cli.main([*argv, "--epochs", "200", "--grid", "tiny", "--quick"]) == 0
    cells = seen.pop("s").cells
    # cart-pole, seeds 0-1, N = 1024: 2 models x 2 seeds trained, 1 + 4 swing-ups
    assert len(cells) == 9
    assert {c.params["n_train"] for c in cells if c.kind == "generalization"} == {1024}
    assert {c.params["grid"] for c in cells if c.kind == "swingup"} == {"tiny"}
    assert cli.main(argv) == 0  # without --quick the BBNN-32768 row stays, at its own N
    sizes = {c.params["n_train"] for c in seen.pop("s").cells if c.kind == "generalization"}
    assert sizes == {1024, 32768}

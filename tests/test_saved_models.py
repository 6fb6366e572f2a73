"""Saved models rebuild from the file alone: every option of every builder of
:mod:`hybridsmm.builders` is recorded, and the loaded model predicts bit for bit what the
saved one did (after calibration, so normalisation and the data-started terms count)."""

from __future__ import annotations

import itertools

import pytest
import torch

import hybridsmm as hs
from hybridsmm import builders
from hybridsmm.components import DISSIPATION_FORMS
from hybridsmm.components.physical import JointArmature
from hybridsmm.exceptions import InvalidValueError, RecordMismatchError
from hybridsmm.experiments.artifacts import (
    load_trained_model,
    read_trained_model_record,
    save_trained_model,
)
from hybridsmm.scaling import calibrate

torch.set_num_threads(1)
D = torch.float64

MASS = ("known", "learned", "known+residual", "physical")
POTENTIAL = ("known", "learned", "zero", "known+residual", "physical")
INPUT = ("known", "gear", "learned", "known+residual")
DISSIPATION = (
    "zero", "known", "friction", "friction_from_data", "learned", "known+residual",
    "friction+residual",
)  # fmt: skip


@pytest.fixture(scope="module")
def cartpole():
    return hs.systems.load("cartpole", "friction")


@pytest.fixture(scope="module")
def data(cartpole):
    return hs.sample_transitions(cartpole, 48, seed=0)


def _round_trip(model, path, data, system=None) -> None:
    torch.manual_seed(1)
    with torch.no_grad():  # move every parameter off its initial value
        for p in model.parameters():
            p.add_(0.01 * torch.randn_like(p))
    calibrate(model, data)
    save_trained_model(model, path, system=system)
    back = load_trained_model(path)  # the path alone
    assert builders.construction_record(back) == builders.construction_record(model)
    x, u = data.x[:16], data.u[:16]
    with torch.no_grad():
        want, got = model.state_derivative(x, u), back.state_derivative(x, u)
    assert torch.equal(want, got), f"{path.name}: {float((want - got).abs().max())}"
    flags = {n: m.from_data for n, m in model.named_modules() if hasattr(m, "from_data")}
    assert flags == {n: m.from_data for n, m in back.named_modules() if hasattr(m, "from_data")}


def _terms(cartpole, data, tmp_path, combos) -> None:
    for i, (m, v, b, f) in enumerate(combos):
        model = hs.from_urdf(cartpole, mass=m, potential=v, input=b, dissipation=f, hidden=(4,))
        _round_trip(model, tmp_path / f"{i}.pt", data)


def test_every_term_option_of_from_urdf(cartpole, data, tmp_path):
    """Every option of every term, each paired with every option of the next term."""
    combos = {(MASS[i % 4], POTENTIAL[i % 5], INPUT[i % 4], DISSIPATION[i % 7]) for i in range(140)}
    assert len(combos) == 140
    _terms(cartpole, data, tmp_path, sorted(combos))


@pytest.mark.slow
def test_every_term_combination_of_from_urdf(cartpole, data, tmp_path):
    """The 4 x 5 x 4 x 7 = 560 term choices of from_urdf (about 50 s on one core)."""
    _terms(cartpole, data, tmp_path, itertools.product(MASS, POTENTIAL, INPUT, DISSIPATION))


@pytest.mark.parametrize("armature", [None, 0.05, [0.05, 0.01], "learnable", "module"])
@pytest.mark.parametrize("physical", ["log_cholesky", "scale"])
def test_armature_and_physical_options(cartpole, data, tmp_path, armature, physical):
    arm = JointArmature(2, [0.02, 0.03], learnable=True) if armature == "module" else armature
    model = hs.from_urdf(cartpole, potential="physical", dissipation="friction_from_data",
                         armature=arm, physical=physical, hidden=(4,))  # fmt: skip
    _round_trip(model, tmp_path / "m.pt", data)
    if armature is None:
        model = hs.from_urdf(cartpole, mass="physical", potential="physical", physical=physical)
        _round_trip(model, tmp_path / "p.pt", data)


@pytest.mark.parametrize("periodic", [False, True])
@pytest.mark.parametrize("form", DISSIPATION_FORMS)
def test_every_build_model_kind_and_option(cartpole, data, tmp_path, periodic, form):
    for kind in sorted(set(builders.MODEL_KINDS) - {"true"}):
        for qnet in builders.QNETS if kind == "smmc" else (builders.DEFAULT_QNET,):
            model = hs.build_model(kind, cartpole, hidden=(4, 4), periodic=periodic,
                                   dissipation_form=form, qnet=qnet)  # fmt: skip
            _round_trip(model, tmp_path / f"{kind}_{qnet}.pt", data)
            assert read_trained_model_record(tmp_path / f"{kind}_{qnet}.pt")["kind"] == kind
    for qnet in builders.QNETS:  # from_urdf's learned networks of q take qnet too
        model = hs.from_urdf(cartpole, mass="learned", potential="learned", input="learned",
                             dissipation="learned", hidden=(4,), periodic=periodic,
                             dissipation_form=form, qnet=qnet, activation="softplus")  # fmt: skip
        _round_trip(model, tmp_path / f"urdf_{qnet}.pt", data)


def test_the_low_level_builders_and_a_users_urdf(cartpole, data, tmp_path):
    nq, nu, mask = 2, 1, cartpole.angle_mask
    for qnet in builders.QNETS:
        parents = cartpole.joint_parents if qnet == "tree" else None
        model = builders.smmc(nq, nu, (4,), "softplus", mask, True, "passive", (True, False),
                              qnet, parents)  # fmt: skip
        _round_trip(model, tmp_path / "smmc.pt", data, system=cartpole)
    _round_trip(builders.smm(nq, nu, (4,), angle_mask=mask, dissipation_form="rest"),
                tmp_path / "smm.pt", data, system=cartpole)  # fmt: skip
    _round_trip(builders.bbnn(nq, nu, (4,), "relu", mask, True), tmp_path / "bb.pt", data,
                system=cartpole)  # fmt: skip
    with pytest.raises(InvalidValueError, match="without a system"):
        save_trained_model(builders.bbnn(nq, nu, (4,)), tmp_path / "x.pt")
    # a URDF of the user's (copied, with its own gear and armature): recorded by path and hash
    urdf = tmp_path / "mine.urdf"
    urdf.write_text(hs.systems.urdf_path("cartpole", "friction").read_text())
    mine = hs.systems.from_urdf(urdf, gear=[2.0], armature=[0.1, 0.0], u_limit=50.0)
    model = hs.from_urdf(mine, dissipation="learned", input="gear", hidden=(4,))
    _round_trip(model, tmp_path / "mine.pt", hs.sample_transitions(mine, 48, seed=0))
    assert load_trained_model(tmp_path / "mine.pt").input.gear.tolist() != [1.0]
    urdf.write_text(urdf.read_text().replace("<robot", "<!-- edited -->\n<robot", 1))
    with pytest.raises(hs.exceptions.CheckpointError, match="changed since"):
        load_trained_model(tmp_path / "mine.pt")
    again = hs.systems.from_urdf(urdf, gear=[2.0], armature=[0.1, 0.0], name="mine")
    assert load_trained_model(tmp_path / "mine.pt", again).nq == 2  # given: it is checked
    urdf.unlink()
    with pytest.raises(hs.exceptions.CheckpointError, match="is not there"):
        load_trained_model(tmp_path / "mine.pt")


@pytest.mark.parametrize(
    "damage",
    [
        lambda r: r.pop("builder"),
        lambda r: r.update(builder=3),
        lambda r: r.update(options=[1]),
        lambda r: r["options"].pop("kind"),
    ],
)
def test_a_damaged_construction_record_is_a_checkpoint_error(cartpole, tmp_path, damage):
    """A record whose builder or options were damaged (a bit flip renaming a key) is refused
    as a corrupt file, not a KeyError."""
    path = tmp_path / "m.pt"
    save_trained_model(hs.build_model("bbnn", cartpole, hidden=(4,)), path)
    blob = torch.load(path, weights_only=True)
    damage(blob["construction"])
    torch.save(blob, path)
    with pytest.raises(hs.exceptions.CheckpointError, match="damaged construction record"):
        load_trained_model(path, kind="bbnn")


def test_a_model_of_modules_is_refused_with_the_remedy(cartpole, tmp_path):
    model = hs.from_urdf(cartpole, dissipation=hs.components.ZeroDissipation(2))
    assert builders.construction_record(model) is None
    with pytest.raises(InvalidValueError, match="no construction record"):
        save_trained_model(model, tmp_path / "m.pt")
    bb = hs.build_model("bbnn", cartpole, hidden=(4,))
    with pytest.raises(RecordMismatchError, match="kind is 'bbnn'") as err:
        save_trained_model(bb, tmp_path / "m.pt", kind="smmc")
    assert err.value.option == "kind" and err.value.given == "smmc"


def test_an_interrupted_run_resumes_from_its_checkpoint_alone(cartpole, data, tmp_path):
    """Trainer.from_checkpoint rebuilds model and config from the file; the resumed run
    ends where the uninterrupted one does, to round-off: about one run in five (in this
    file, on a 2-core machine) the learnable armature of the resumed run differs in its last
    bits (cause not found; uninterrupted runs repeat bit for bit), so the check is
    relative 1e-10, far below what a resume that lost the optimiser state, the shuffling
    generator or an epoch would give (differences of the learning rate's order, 1e-3)."""
    from hybridsmm.training import Trainer, TrainingConfig

    cfg = TrainingConfig(epochs=5, batch_size=16, patience=None, progress=False,
                         checkpoint_path=str(tmp_path / "ck.pt"), checkpoint_every=1,
                         overwrite_checkpoint=True)  # fmt: skip

    def fresh():
        torch.manual_seed(0)
        return hs.from_urdf(cartpole, dissipation="friction_from_data", armature="learnable")

    full = fresh()
    Trainer(full, cfg).fit(data)

    class Interrupt(Exception):
        pass

    def stop(epoch, record):
        if epoch == 2:
            raise Interrupt

    with pytest.raises(Interrupt):
        Trainer(fresh(), cfg).fit(data, callback=stop)
    trainer = Trainer.from_checkpoint(tmp_path / "ck.pt")
    assert trainer.config == cfg
    trainer.fit(data, resume_from=tmp_path / "ck.pt")
    for a, b in zip(full.state_dict().values(), trainer.model.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-14)
    blob = torch.load(tmp_path / "ck.pt", weights_only=True)
    del blob["construction"]
    torch.save(blob, tmp_path / "old.pt")
    with pytest.raises(hs.exceptions.CheckpointError, match="no construction record.*resume_from"):
        Trainer.from_checkpoint(tmp_path / "old.pt")


def test_python_api_errors_name_arguments_not_command_line_flags(cartpole, tmp_path):
    """The library's errors about saved models speak of the call's arguments (kind=,
    system=), never of the command line's flags (--model, --variant, --checkpoint)."""
    from hybridsmm.experiments.swingup import run_swingup

    path = save_trained_model(hs.build_model("bbnn", cartpole, hidden=(4,)), tmp_path / "m.pt")
    calls = [
        lambda: load_trained_model(path, kind="smmc"),
        lambda: load_trained_model(path, hs.systems.load("cartpole")),
        lambda: load_trained_model(tmp_path / "none.pt"),
        lambda: run_swingup("cartpole", "bbnn", None, grid="tiny"),
        lambda: run_swingup("cartpole", "true", path, grid="tiny"),
    ]
    for call in calls:
        with pytest.raises(hs.exceptions.HybridSMMError) as err:
            call()
        assert " --" not in str(err.value), str(err.value)

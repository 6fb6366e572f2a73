"""Identify what a URDF lacks: gears, armature and friction of a 7-DoF arm from its log
=======================================================================================

The "true" plant is the Panda arm of example-robot-data (gripper fingers fixed, 7 joints)
with what its URDF omits: a gear on every joint (ratios 100 and 50), rotor inertia
reflected through them (armature a = G² J_r, up to ~50x the links' own inertia at the
wrist), and viscous plus smooth Coulomb joint friction. Its inputs are logged in actuator
units (the motor torque u = τ/G), as a real drive reports them. From one log of random
transitions (``TransitionDataset.from_arrays``, no system-name games) three models are fitted:

* ``hybrid``: the URDF's rigid body (Pinocchio) plus actuator terms, learnable gears and
  armature and learnable joint friction,
  ``hs.from_urdf(urdf, input="gear", armature="learnable", dissipation="friction_from_data")``
  (started from the data by linear least squares, then trained; still one fused ABA call);
* ``smmc``: a fully learned SMM-C (calibrated to the data's units);
* ``bbnn``: the black-box network.

The script prints test MSE of each, the identified gear, armature and friction against the
true values (relative errors), writes the URDF with the identified values, and compares
computed-torque tracking on the true plant driven by each model (the BBNN through its local
control-affine approximation) with the true model's own.

Outputs in ``--out``: ``identify_arm.json``, ``identify_arm.png``, ``panda_identified.urdf``.

Run: ``python examples/identify_arm.py [--quick] [--out DIR]`` (headless, single-threaded;
the full run takes about 6 minutes on one thread, ``--quick`` is the CI smoke test whose
numbers mean nothing).

Results
-------

A full-size run (2048 transitions, 150 epochs per model), regenerated with
``python examples/identify_arm.py --out docs/results/examples/identify_arm``: the hybrid's
test MSE is 1.1e-8 against 1.3e-2 (SMM-C) and 3.8e-2 (BBNN); it recovers every gear,
armature and friction coefficient to within 0.4 %, and its computed-torque tracking on the
true plant (RMS 1.234e-3 rad) equals the true model's, where the SMM-C's is 4.2e-2, the
BBNN's 1.0e-1, and the URDF alone (no gears, no armature) diverges.

.. image:: /results/examples/identify_arm/identify_arm.png
   :alt: test MSE of each model, and the tracking error of computed torque on the true plant

.. literalinclude:: /results/examples/identify_arm/output.txt
   :language: text
"""
# sphinx_gallery_thumbnail_path = "results/examples/identify_arm/identify_arm.png"

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

import hybridsmm as hs  # noqa: E402
from hybridsmm.control import (  # noqa: E402
    ComputedTorqueController,
    LocalAffineComputedTorque,
    SinusoidalReference,
)
from hybridsmm.data import TransitionDataset, train_val_split  # noqa: E402
from hybridsmm.experiments.artifacts import save_result  # noqa: E402
from hybridsmm.identification import write_identified_urdf  # noqa: E402
from hybridsmm.training import Trainer, TrainingConfig  # noqa: E402
from hybridsmm.urdf_tools import lock_joints, movable_joints, write_urdf_parameters  # noqa: E402

DT = 0.01
GEAR = np.array([100.0, 100.0, 100.0, 100.0, 50.0, 50.0, 50.0])
ROTOR = np.array([1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 4.0e-5, 4.0e-5, 4.0e-5])  # J_r [kg·m²]
ARMATURE = GEAR**2 * ROTOR  # [1, 1, 1, 1, 0.1, 0.1, 0.1] kg·m²
VISCOUS = np.array([2.0, 2.0, 1.5, 1.5, 0.5, 0.5, 0.5])  # [N·m·s/rad]
COULOMB = np.array([1.0, 1.0, 0.8, 0.8, 0.3, 0.3, 0.3])  # [N·m]
Q_NOMINAL = np.array([0.0, -0.3, 0.0, -1.8, 0.0, 1.6, 0.8])
KP, KD = 100.0, 20.0
FINGERS = ["panda_finger_joint1", "panda_finger_joint2"]  # locked shut (0 m)


def arm_urdfs(out: Path) -> tuple[Path, Path]:
    """The Panda with its fingers locked shut (the user's URDF) and the same with the true
    friction in ``<dynamics>`` (only the plant knows it)."""
    src = hs.systems.example_robot_urdf("panda_description/urdf/panda.urdf")
    user = lock_joints(src, out / "panda_arm.urdf", FINGERS, overwrite=True)
    joints = movable_joints(user)
    friction = {n: (float(VISCOUS[k]), float(COULOMB[k])) for k, n in enumerate(joints)}
    truth = write_urdf_parameters(
        user, out / "panda_arm_true.urdf", dynamics=friction, overwrite=True
    )
    return user, truth


def make_log(plant, angle_mask, n: int, seed: int) -> TransitionDataset:
    """Random transitions near the working pose, inputs in actuator units (u = τ/G)."""
    g = torch.Generator().manual_seed(seed)
    nq = len(angle_mask)
    q = torch.from_numpy(Q_NOMINAL) + (torch.rand(n, nq, generator=g, dtype=torch.float64) * 2 - 1)
    v = (torch.rand(n, nq, generator=g, dtype=torch.float64) * 2 - 1) * 2.0
    u = torch.randn(n, nq, generator=g, dtype=torch.float64) * 0.3
    x = torch.cat([q, v], -1)
    with torch.no_grad():
        x_next = hs.RK4(plant, DT).step(x, u)
    return TransitionDataset.from_arrays(x, u, x_next, DT, angle_mask=angle_mask)


def track(plant, controller, reference, steps, nq):
    q0, v0, _ = reference(0.0)
    try:
        xs, _ = hs.rollout(hs.RK4(plant, DT), torch.cat([q0, v0]), policy=controller, steps=steps)
    except hs.NonFiniteError:
        return np.full((steps + 1, nq), np.nan), math.inf
    ts = DT * np.arange(steps + 1)
    qd = torch.stack([reference(float(t))[0] for t in ts])
    err = (qd - xs[:, :nq]).numpy()
    return err, float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


def _rel(est, true):
    est, true = np.asarray(est, float), np.asarray(true, float)
    return (np.abs(est - true) / np.abs(true)).tolist()


def _num(v):
    return v if math.isfinite(v) else None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny data and training (CI)")
    ap.add_argument("--out", default="example_output", help="output folder")
    ap.add_argument("--samples", type=int, default=2048)
    ap.add_argument("--epochs", type=int, default=150, help="epochs of the hybrid")
    ap.add_argument("--net-epochs", type=int, default=150, help="epochs of SMM-C and BBNN")
    ap.add_argument("--seconds", type=float, default=2.0, help="tracking duration [s]")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.quick:
        args.samples, args.epochs, args.net_epochs, args.seconds = 256, 3, 2, 0.2
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    user_urdf, true_urdf = arm_urdfs(out)
    truth = hs.systems.from_urdf(true_urdf, gear=GEAR, armature=ARMATURE, name="panda_arm")
    user = hs.systems.from_urdf(user_urdf, name="panda_arm")  # links only: no drives
    plant = truth.true_model
    log = make_log(plant, user.angle_mask, args.samples, args.seed)
    test = make_log(plant, user.angle_mask, max(512, args.samples // 2), args.seed + 1)
    train, val = train_val_split(log, 0.1, seed=args.seed)

    builders = {
        "hybrid": lambda: hs.from_urdf(
            user, input="gear", armature="learnable", dissipation="friction_from_data"
        ),
        "smmc": lambda: hs.build_model("smmc", user),
        "bbnn": lambda: hs.build_model("bbnn", user),
    }
    models, results = {}, {}
    for name, build in builders.items():
        model = build()
        epochs = args.epochs if name == "hybrid" else args.net_epochs
        cfg = TrainingConfig(epochs=epochs, patience=None, progress=False, seed=args.seed)
        t0 = time.perf_counter()
        res = Trainer(model, cfg).fit(train, val)
        for p in model.parameters():
            p.requires_grad_(False)
        mse = float(hs.metrics.one_step_errors(model, test).pow(2).sum(-1).mean())
        models[name] = model
        results[name] = {
            "test_mse": mse,
            "best_val_loss": res.best_val_loss,
            "train_s": time.perf_counter() - t0,
            "epochs": epochs,
            "physical_parameters": res.physical_parameters,
            "warnings": res.diagnostics.get("warnings", []),
        }
        print(f"{name:>6}: test MSE {mse:.3e} ({results[name]['train_s']:.0f} s, {epochs} epochs)")
    results["true"] = {
        "test_mse": float(hs.metrics.one_step_errors(plant, test).pow(2).sum(-1).mean())
    }

    ident = results["hybrid"]["physical_parameters"]
    names = list(user.robot.joint_names)
    est = {k: [ident[k][n] for n in names] for k in ("gear", "armature", "viscous", "coulomb")}
    true = {"gear": GEAR, "armature": ARMATURE, "viscous": VISCOUS, "coulomb": COULOMB}
    rel = {k: _rel(est[k], true[k]) for k in est}
    print(f"{'joint':>14} " + " ".join(f"{k:>21}" for k in est))
    for j, n in enumerate(names):
        cells = " ".join(f"{est[k][j]:9.4g} / {true[k][j]:<9.4g}  " for k in est)
        print(f"{n:>14} {cells}")
    for k in est:
        print(f"max relative error of {k}: {max(rel[k]):.2%}")
    urdf_out = write_identified_urdf(
        models["hybrid"], user_urdf, out / "panda_identified.urdf", overwrite=True
    )

    amp = np.array([0.3, 0.3, 0.3, 0.3, 0.4, 0.4, 0.4])
    reference = SinusoidalReference(amp, [1.5, 2.0, 1.0, 2.5, 3.0, 2.0, 1.5], 0.0, Q_NOMINAL)
    controllers = {
        "true": ComputedTorqueController(plant, reference, KP, KD, dt=DT),
        "hybrid": ComputedTorqueController(models["hybrid"], reference, KP, KD, dt=DT),
        "smmc": ComputedTorqueController(models["smmc"], reference, KP, KD, dt=DT),
        "bbnn": LocalAffineComputedTorque(models["bbnn"], reference, KP, KD, dt=DT),
        "urdf_only": ComputedTorqueController(hs.from_urdf(user), reference, KP, KD, dt=DT),
    }
    steps = max(2, round(args.seconds / DT))
    errs = {}
    for name, ctl in controllers.items():
        errs[name], rms = track(plant, ctl, reference, steps, truth.nq)
        results.setdefault(name, {})["tracking_rms_rad"] = _num(rms)
        print(f"{name:>9}: computed-torque RMS tracking error {rms:.3e} rad")

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    kinds = ["hybrid", "smmc", "bbnn"]
    ax[0].bar(kinds + ["true"], [results[k]["test_mse"] + 1e-30 for k in kinds + ["true"]])
    ax[0].set_yscale("log")
    ax[0].set_ylabel("test one-step MSE")
    ts = DT * np.arange(steps + 1)
    for name, e in errs.items():
        ax[1].semilogy(ts, np.linalg.norm(e, axis=1) + 1e-12, label=name)
    ax[1].set_xlabel("t [s]")
    ax[1].set_ylabel("‖q_d − q‖ [rad]")
    ax[1].legend(fontsize=8)
    fig.suptitle("Panda with gears, armature and friction its URDF omits")
    fig.tight_layout()
    png = out / "identify_arm.png"
    fig.savefig(png, dpi=120)
    plt.close(fig)
    summary = {
        "settings": vars(args) | {"dt": DT, "kp": KP, "kd": KD},
        "true": {k: v.tolist() for k, v in true.items()},
        "identified": est,
        "relative_error": rel,
        "models": results,
        "identified_urdf": str(urdf_out),
    }
    path = out / "identify_arm.json"
    save_result(summary, path)
    print(f"wrote {path}, {png} and {urdf_out}")
    return summary


if __name__ == "__main__":
    main()

"""A robot the library has never seen: the Panda arm (7 revolute joints, spatial, fingers
fixed; links only, u = joint torque), fully learned SMM-C against the BBNN, from random
transitions near a working pose (q within 1 rad of it, |q̇| < 2 rad/s, u ~ N(0, 5²) N·m,
dt = 0.01 s, one RK4 step of the URDF's dynamics), 2000 epochs, patience 500.

    python unseen_panda.py MODEL N SEED

MODEL: ``bbnn``, ``gram``, ``fourier``, ``tree`` (the SMM-C's ``qnet``), ``gram+wide`` (the
Gram mass network with 128 harmonics instead of 32), ``gram+urdfM`` (the URDF's mass matrix,
the rest learned), ``gram+small``, ``tree+small`` (the Gram read-out's weights started at a
tenth of PyTorch's initialisation; ``gram+small`` is ``qnet="gram_small"``'s network). The
``tree`` and ``tree+small`` lines of ``unseen.jsonl`` were run when ``qnet="tree"`` started
its read-out at PyTorch's initialisation; it starts at a tenth since, so ``tree+small``'s
line is today's ``tree`` (and ``tree+small`` now starts at a hundredth). Test set: 8192 transitions of another seed. Appends to ``unseen.jsonl``.
"""

import json
import sys
import tempfile
import time
from pathlib import Path

import torch

import hybridsmm as hs
from hybridsmm.data import TransitionDataset, train_val_split
from hybridsmm.metrics import test_mse
from hybridsmm.training import Trainer, TrainingConfig
from hybridsmm.urdf_tools import lock_joints

torch.set_num_threads(1)
kind, n, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
DT = 0.01
Q0 = torch.tensor([0.0, -0.3, 0.0, -1.8, 0.0, 1.6, 0.8], dtype=torch.float64)
out = Path(__file__).parent
urdf = Path(tempfile.mkdtemp()) / "panda_arm.urdf"  # the edited URDF, outside the repository
src = hs.systems.example_robot_urdf("panda_description/urdf/panda.urdf")
lock_joints(src, urdf, ["panda_finger_joint1", "panda_finger_joint2"])  # 7 joints
system = hs.systems.from_urdf(urdf, name="panda_arm")
plant = system.true_model


def log(m, s):
    g = torch.Generator().manual_seed(s)
    q = Q0 + (torch.rand(m, 7, generator=g, dtype=torch.float64) * 2 - 1)
    v = (torch.rand(m, 7, generator=g, dtype=torch.float64) * 2 - 1) * 2.0
    u = torch.randn(m, 7, generator=g, dtype=torch.float64) * 5.0
    x = torch.cat([q, v], -1)
    with torch.no_grad():
        xn = hs.RK4(plant, DT).step(x, u)
    return TransitionDataset.from_arrays(x, u, xn, DT, angle_mask=system.angle_mask)


train, val = train_val_split(log(n, seed), 0.1, seed)
test = log(8192, 10_000 + seed)
torch.manual_seed(seed)
base = kind.split("+")[0]
model = (
    hs.build_model("bbnn", system) if base == "bbnn" else hs.build_model("smmc", system, qnet=base)
)
if "wide" in kind:  # the Gram mass network with 128 harmonics
    model.mass = hs.components.GramMassMatrixNet(
        7, 128, radians=system.angle_mask, invariant=system.base_joint_mask
    ).double()
if "small" in kind:  # the Gram read-out's weights at a tenth of PyTorch's initialisation
    with torch.no_grad():
        model.mass.net.layers[-1].weight.mul_(0.1)
if "urdfM" in kind:
    model.mass = hs.components.PinocchioMassMatrix(system.robot)
t0 = time.perf_counter()
res = Trainer(
    model,
    TrainingConfig(
        epochs=2000,
        patience=500,
        seed=seed,
        progress=False,
        compile=base != "bbnn" and "urdfM" not in kind,
    ),
).fit(train, val)
still = float(((test.x_next - test.x) ** 2).sum(-1).mean())
r = {
    "robot": "panda_arm",
    "model": kind,
    "n": n,
    "seed": seed,
    "test": test_mse(model, test),
    "no_motion": still,
    "train": res.final_train_loss,
    "best": res.best_epoch,
    "s": round(time.perf_counter() - t0),
}
print(json.dumps(r), flush=True)
with open(out / "unseen.jsonl", "a") as f:
    f.write(json.dumps(r) + "\n")

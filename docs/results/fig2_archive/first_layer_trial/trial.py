"""Screen changes of the SMM-C's configuration networks on the paper's protocol.

Usage: ``python trial.py KIND SYSTEM N SEED RULE`` with KIND ``Monly`` (a URDF model with a
learned mass matrix only: the URDF's potential and input matrix, no dissipation), ``smmc``
or ``bbnn``, built with ``qnet="paper"`` (the tanh networks) and then changed by RULE, a
``+``-joined list of

* ``drop``: the mass network's first-layer column of q0 (the base joint) zeroed and frozen;
* ``sin``: the mass network's first layer sinusoidal, its angle columns multiplied by the
  angle's spread in the training data (frequencies per radian at initialisation);
* ``sinVB``: the same for the potential and input-matrix networks too;
* ``sinall``: every MLP's first layer sinusoidal, weights times ``omega=X`` (default 1);
* ``rad``: with ``sin``/``sinVB``, angles fed in radians instead (shift 0, scale 1);
* ``per``: periodic angle inputs.

Trained with 2000 epochs, patience 500, 10 % validation, evaluated on the paper's test set.
Appends one JSON line to ``screens.jsonl``.
"""

import json
import sys
import time

import torch

import hybridsmm as hs
from hybridsmm.builders import build_model
from hybridsmm.components import MLP
from hybridsmm.components.input_matrix import InputMatrixNet
from hybridsmm.components.mass_matrix import CholeskyMassMatrixNet
from hybridsmm.components.potential import PotentialNet
from hybridsmm.data import paper_test_set, sample_transitions, train_val_split
from hybridsmm.metrics import test_mse
from hybridsmm.protocol import paper_widths
from hybridsmm.scaling import calibrate
from hybridsmm.training import Trainer, TrainingConfig

torch.set_num_threads(1)
kind, system, n, seed, rule = (
    sys.argv[1],
    sys.argv[2],
    int(sys.argv[3]),
    int(sys.argv[4]),
    sys.argv[5],
)
tokens = rule.split("+")
omega = next((float(t.split("=")[1]) for t in tokens if t.startswith("omega=")), 1.0)
sys_ = hs.systems.load(system)
train, val = train_val_split(sample_transitions(sys_, n, seed), 0.1, seed)
torch.manual_seed(seed)
if kind == "Monly":
    # the tanh Cholesky network mass="learned" built when this trial ran (before qnet="gram")
    paper_mass = CholeskyMassMatrixNet(sys_.nq, paper_widths(system)[0], "tanh")
    model = hs.from_urdf(
        sys_, mass=paper_mass, potential="known", input="known", dissipation="zero"
    )
else:
    extra = {"qnet": "paper"} if kind == "smmc" else {}
    model = build_model(kind, sys_, periodic="per" in tokens, **extra)
nq = sys_.nq
angle = torch.as_tensor(sys_.angle_mask, dtype=torch.bool)
q = train.x[:, :nq]
scale = torch.ones(nq, dtype=q.dtype) if "rad" in tokens else q.std(0)
q_nets = (CholeskyMassMatrixNet,) + ((PotentialNet, InputMatrixNet) if "sinVB" in tokens else ())
for m in model.modules():
    if isinstance(m, CholeskyMassMatrixNet) and "drop" in tokens:
        W = m.net.layers[0].weight
        with torch.no_grad():
            W[:, 0] = 0.0
        keep = torch.ones_like(W)
        keep[:, 0] = 0.0
        W.register_hook(lambda g, keep=keep: g * keep)
    if isinstance(m, q_nets) and ({"sin", "sinVB"} & set(tokens)):
        m.net.first_activation = "sin"
        with torch.no_grad():
            m.net.layers[0].weight.mul_(torch.where(angle, scale, torch.ones_like(scale)))
    if isinstance(m, MLP) and "sinall" in tokens:
        m.first_activation = "sin"
        with torch.no_grad():
            m.layers[0].weight.mul_(omega)
if "rad" in tokens:  # the sinusoidal layers take angles in radians
    calibrate(model, train)
    for m in model.modules():
        if isinstance(m, q_nets) and m.net.first_activation == "sin":
            with torch.no_grad():
                m.net.in_shift.copy_(torch.where(angle, 0.0, m.net.in_shift))
                m.net.in_scale.copy_(torch.where(angle, 1.0, m.net.in_scale))
            m.net._refresh_normalized()
t0 = time.perf_counter()
config = TrainingConfig(epochs=2000, patience=500, seed=seed, progress=False, compile=True)
res = Trainer(model, config).fit(train, val)
out = {
    "kind": kind,
    "system": system,
    "n": n,
    "seed": seed,
    "rule": rule,
    "test": test_mse(model, paper_test_set(sys_, None)),
    "train": res.final_train_loss,
    "best": res.best_epoch,
    "s": time.perf_counter() - t0,
}
print(json.dumps(out), flush=True)
with open("screens.jsonl", "a") as f:
    f.write(json.dumps(out) + "\n")

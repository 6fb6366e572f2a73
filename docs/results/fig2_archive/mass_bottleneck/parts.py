"""Which learned term limits the raw-angle SMM-C: URDF models that learn only some terms.

Usage: ``python parts.py VARIANT SYSTEM N SEED`` with VARIANT one of

* ``VBFonly``: the URDF's mass matrix; learned potential, input matrix and dissipation;
* ``Monly``: a learned mass matrix; the URDF's potential and input matrix, no dissipation;

trained at the paper's protocol (2000 epochs, patience 500, 10 % validation, raw angles)
and evaluated on the paper's test set. Appends one JSON line to ``parts.jsonl``.
"""

import json
import sys
import time

import torch

import hybridsmm as hs
from hybridsmm.components import CholeskyMassMatrixNet
from hybridsmm.data import paper_test_set, sample_transitions, train_val_split
from hybridsmm.metrics import test_mse
from hybridsmm.protocol import paper_widths
from hybridsmm.training import Trainer, TrainingConfig

VARIANTS = {
    "Monly": {"mass": "learned", "potential": "known", "input": "known", "dissipation": "zero"},
    "VBFonly": {
        "mass": "known",
        "potential": "learned",
        "input": "learned",
        "dissipation": "learned",
    },
}

torch.set_num_threads(1)
name, system, n, seed = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
sys_ = hs.systems.load(system)
train, val = train_val_split(sample_transitions(sys_, n, seed), 0.1, seed)
torch.manual_seed(seed)
# the networks "learned" built when this trial ran (before qnet="gram"): tanh, and a
# Cholesky mass network without diag_init
kw = dict(VARIANTS[name])
if kw["mass"] == "learned":
    kw["mass"] = CholeskyMassMatrixNet(sys_.nq, paper_widths(system)[0], "tanh")
model = hs.from_urdf(sys_, qnet="paper", **kw)
t0 = time.perf_counter()
config = TrainingConfig(epochs=2000, patience=500, seed=seed, progress=False)
res = Trainer(model, config).fit(train, val)
out = {
    "name": name,
    "system": system,
    "n": n,
    "seed": seed,
    "test": test_mse(model, paper_test_set(sys_, None)),
    "train": res.final_train_loss,
    "best": res.best_epoch,
    "s": time.perf_counter() - t0,
}
print(json.dumps(out), flush=True)
with open("parts.jsonl", "a") as f:
    f.write(json.dumps(out) + "\n")

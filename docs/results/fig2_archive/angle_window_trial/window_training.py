"""The paper-protocol training of one model with its networks' angle inputs reduced into
the data's two-turn window [-2π, 2π) (the RK4 stages of states near ±2π leave it).

Usage: ``python window_training.py KIND SYSTEM N SEED [INPUTS]`` (KIND ``smmc`` or
``bbnn``; INPUTS ``window``, the default, or ``raw`` for the library's rule as it is): the
library's defaults (raw angles, calibrated), 2000 epochs, patience 500, 10 % validation,
evaluated on the paper's test set. Appends one JSON line to ``window_training.jsonl`` with
the test MSE and the share of it from test states within 0.35 rad of ±2π.
"""

import json
import math
import sys
import time
import types

import torch

import hybridsmm as hs
from hybridsmm.components._mlp import MLP
from hybridsmm.data import paper_test_set, sample_transitions, train_val_split
from hybridsmm.metrics import one_step_errors
from hybridsmm.training import Trainer, TrainingConfig

torch.set_num_threads(1)
kind, system, n, seed = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
inputs = sys.argv[5] if len(sys.argv) > 5 else "window"
sys_ = hs.systems.load(system)
nq, amask = sys_.nq, torch.tensor(sys_.angle_mask)
train, val = train_val_split(sample_transitions(sys_, n, seed), 0.1, seed)
torch.manual_seed(seed)
model = hs.build_model(kind, sys_)
period = 4 * math.pi
for net in model.modules() if inputs == "window" else ():
    if isinstance(net, MLP) and not any(net.periodic):  # inputs [q, ...]: reduce the angles
        mask = torch.zeros(net.in_features, dtype=torch.bool)
        mask[:nq] = amask

        def _reduced(self, x, _orig=MLP._normalize_in, _mask=mask):
            return _orig(self, torch.where(_mask, x - period * torch.round(x / period), x))

        net._normalize_in = types.MethodType(_reduced, net)
t0 = time.perf_counter()
config = TrainingConfig(epochs=2000, patience=500, seed=seed, progress=False, compile=True)
res = Trainer(model, config).fit(train, val)
test = paper_test_set(sys_, None)
e = one_step_errors(model, test)
se = (e * e).sum(-1)
edge = (2 * math.pi - test.x[:, :nq].abs())[:, amask].min(-1).values < 0.35
out = {
    "kind": kind,
    "system": system,
    "n": n,
    "seed": seed,
    "inputs": inputs,
    "test": float(se.mean()),
    "edge_share": float(se[edge].sum() / se.sum()),
    "train": res.final_train_loss,
    "best_epoch": res.best_epoch,
    "s": time.perf_counter() - t0,
}
print(json.dumps(out), flush=True)
with open("window_training.jsonl", "a") as f:
    f.write(json.dumps(out) + "\n")

"""Screen the initial frequencies of the SMM-C's sinusoidal first layers (2026-12-24).

Usage: ``python trial.py SYSTEM N SEED RULE``. The model is ``build_model("smmc", system,
qnet="sin")`` (the default before this trial: sinusoidal first layers on the raw angles of
M, V and B, weights per radian at PyTorch's initialisation, the mass network free of the
base joints), changed by RULE, a ``+``-joined list of

* ``intK``: the angle weights of every sinusoidal first layer set to random integers in
  {-K, ..., K} per radian, and its biases to uniform on [-pi, pi) (drawn from a generator
  seeded with 1000 + SEED, apart from the model's own initialisation);
* ``sin``: no change (the ``qnet="sin"`` baseline);
* ``zero``: no F̃ at all; ``rest``, ``passive``: that form of F̃ (see ``DissipationNet``).

Trained with the paper's protocol (2000 epochs, patience 500, 10 % validation, raw angles)
and evaluated on the paper's test set. Appends one JSON line to ``screens.jsonl``. The
library's ``qnet="fourier"`` is ``int1`` drawn from the global generator instead.
"""

import json
import math
import sys
import time

import torch

import hybridsmm as hs
from hybridsmm.builders import build_model
from hybridsmm.components import MLP
from hybridsmm.components.dissipation import ZeroDissipation
from hybridsmm.data import paper_test_set, sample_transitions, train_val_split
from hybridsmm.metrics import test_mse
from hybridsmm.training import Trainer, TrainingConfig

torch.set_num_threads(1)
system, n, seed, rule = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
tokens = rule.split("+")
sys_ = hs.systems.load(system)
train, val = train_val_split(sample_transitions(sys_, n, seed), 0.1, seed)
torch.manual_seed(seed)
form = next((t for t in tokens if t in ("rest", "passive")), "free")
model = build_model("smmc", sys_, qnet="sin", dissipation_form=form)
if "zero" in tokens:
    model.dissipation_term = ZeroDissipation(sys_.nq)
k = next((int(t[3:]) for t in tokens if t.startswith("int")), None)
g = torch.Generator().manual_seed(1000 + seed)
for m in model.modules():
    if k and isinstance(m, MLP) and m.first_activation == "sin" and any(m.radians):
        cols = m._lin_idx.tolist()
        W, b = m.layers[0].weight, m.layers[0].bias
        with torch.no_grad():
            for i in (j for j, r in enumerate(m.radians) if r):
                W[:, cols.index(i)] = torch.randint(-k, k + 1, (W.shape[0],), generator=g).double()
            b.copy_((torch.rand(b.shape, generator=g, dtype=b.dtype) * 2 - 1) * math.pi)
t0 = time.perf_counter()
config = TrainingConfig(epochs=2000, patience=500, seed=seed, progress=False, compile=True)
res = Trainer(model, config).fit(train, val)
out = {
    "system": system,
    "n": n,
    "seed": seed,
    "rule": rule,
    "test": test_mse(model, paper_test_set(sys_, None)),
    "train": res.final_train_loss,
    "best": res.best_epoch,
    "s": round(time.perf_counter() - t0),
}
print(json.dumps(out), flush=True)
with open("screens.jsonl", "a") as f:
    f.write(json.dumps(out) + "\n")

"""One Fig. 2 cell with the Gram read-out started smaller, or with ``qnet="tree"``.

Usage: ``python training_screen.py SYSTEM N SEED SCALE [QNET]``: exactly a study cell
(``hybridsmm generalization --system SYSTEM --model smmc --n-train N --seed SEED --epochs
2000`` with patience 500: the same data, seed, protocol and paper test set; trained
through ``torch.compile``) except that the mass network's read-out weights are multiplied
by ``SCALE`` after ``build_model`` (QNET default ``"gram"``). Prints one JSON line.
"""

import json
import sys
import time

import torch

import hybridsmm as hs
from hybridsmm.builders import build_model
from hybridsmm.data import paper_test_set, sample_transitions, train_val_split
from hybridsmm.metrics import evaluate_model
from hybridsmm.training import Trainer, TrainingConfig

torch.set_num_threads(1)
system, n, seed, scale = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
qnet = sys.argv[5] if len(sys.argv) > 5 else "gram"
sys_ = hs.systems.load(system)
train, val = train_val_split(sample_transitions(sys_, n, seed), 0.1, seed)
test = paper_test_set(sys_)
torch.manual_seed(seed)
net = build_model("smmc", sys_, qnet=qnet)
with torch.no_grad():
    net.mass.net.layers[-1].weight.mul_(scale)
t0 = time.perf_counter()
res = Trainer(
    net, TrainingConfig(epochs=2000, patience=500, seed=seed, progress=False, compile=True)
).fit(train, val)
mse = evaluate_model(net, test)["mse"]
print(
    json.dumps(
        {
            "system": system,
            "n": n,
            "seed": seed,
            "scale": scale,
            "qnet": qnet,
            "test": mse,
            "train": res.final_train_loss,
            "best": res.best_epoch,
            "epochs": res.epochs_run,
            "s": round(time.perf_counter() - t0),
        }
    ),
    flush=True,
)

"""Trial: the paper protocol with a cosine learning-rate schedule instead of the step."""

import json
import math
import sys
import time

import torch

import hybridsmm as hs
from hybridsmm.data import paper_test_set, sample_transitions, train_val_split
from hybridsmm.metrics import one_step_errors
from hybridsmm.training import Trainer, TrainingConfig

torch.set_num_threads(1)
kind, system, n, seed, sched = (
    sys.argv[1],
    sys.argv[2],
    int(sys.argv[3]),
    int(sys.argv[4]),
    sys.argv[5],
)
floor = float(sys.argv[6]) if len(sys.argv) > 6 else 1e-2


class Cfg(TrainingConfig):
    def lr_at(self, epoch):
        if sched == "cos":
            return self.lr * (
                floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * epoch / self.epochs))
            )
        return super().lr_at(epoch)


sys_ = hs.systems.load(system)
train, val = train_val_split(sample_transitions(sys_, n, seed), 0.1, seed)
torch.manual_seed(seed)
model = hs.build_model(kind, sys_)
t0 = time.perf_counter()
config = Cfg(epochs=2000, patience=500, seed=seed, progress=False, compile=True)
res = Trainer(model, config).fit(train, val)
test = paper_test_set(sys_, None)
e = one_step_errors(model, test)
se = (e * e).sum(-1)
out = dict(
    kind=kind,
    system=system,
    n=n,
    seed=seed,
    sched=sched,
    floor=floor,
    test=float(se.mean()),
    train=res.final_train_loss,
    val=res.best_val_loss,
    best_epoch=res.best_epoch,
    s=time.perf_counter() - t0,
)
print(json.dumps(out), flush=True)
with open("lr_trial.jsonl", "a") as f:
    f.write(json.dumps(out) + "\n")

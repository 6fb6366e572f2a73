import sys, math, torch, numpy as np
from hybridsmm.systems import load
from hybridsmm.data import paper_test_set
from hybridsmm.experiments.artifacts import load_trained_model
from hybridsmm.metrics import one_step_errors
from hybridsmm.components import _mlp
torch.set_num_threads(1)
system, n = sys.argv[1], sys.argv[2]
sys_ = load(system)
test = paper_test_set(sys_, None)
mask = list(sys_.angle_mask); nq = len(mask)
orig = _mlp.MLP._normalize_in
ON = [False]
def patched(self, x):
    if ON[0]:
        idx = [i for i in range(min(nq, self.in_features)) if mask[i]]
        if idx:
            x = x.clone()
            for i in idx:
                c = x[..., i]
                tp = 2 * math.pi
                c = torch.where(c > tp, c - tp, torch.where(c < -tp, c + tp, c))
                x[..., i] = c
    return orig(self, x)
_mlp.MLP._normalize_in = patched
for kind in ["smmc", "bbnn"]:
  for seed in [0, 1, 2]:
    p = f"docs/results/fig2/models/{system}_{kind}_{n}_{seed}.pt"
    m = load_trained_model(kind, sys_, p)
    r = []
    for on in (False, True):
        ON[0] = on
        e = one_step_errors(m, test).numpy()
        r.append((e**2).sum(1).mean())
    print(kind, seed, "raw %.3g  shifted-into-range %.3g" % tuple(r), flush=True)

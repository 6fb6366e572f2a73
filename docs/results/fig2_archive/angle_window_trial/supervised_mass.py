"""How well can the SMM-C's mass network represent the true M(q) from raw angles?

Usage: ``python supervised_mass.py SYSTEM WIDTH INPUTS`` with INPUTS ``raw``, ``window``
(raw angles reduced into the data's two-turn window [-2π, 2π) before the network) or
``periodic`` ((cos, sin) inputs).

The SMM-C's Cholesky mass network (diag_init 10, hidden (WIDTH,)*3, calibrated on the
N = 1024 seed-0 training set) is fitted by regression to the true M(q) at that set's
positions: 8000 AdamW steps of batch 256 (the step count of the paper's protocol at
N = 1024), lr 1e-3 halved at half. It is then put into a URDF model with the true V and B
and evaluated on 8192 paper test transitions. Appends one JSON line to ``supervised.jsonl``:
relative squared errors of M and of the Coriolis force C q̇ (uniform test states), the test
MSE, and the share of that MSE from the 5.5 % of test states within 0.35 rad of ±2π.
"""

import json
import math
import sys
import types

import torch

import hybridsmm as hs
from hybridsmm.builders import _periodic
from hybridsmm.components import CholeskyMassMatrixNet
from hybridsmm.components._mlp import MLP
from hybridsmm.data import paper_test_set, sample_transitions, train_val_split
from hybridsmm.metrics import one_step_errors
from hybridsmm.protocol import paper_widths
from hybridsmm.scaling import calibrate

torch.set_num_threads(1)
system, width, inputs = sys.argv[1], int(sys.argv[2]), sys.argv[3]
sys_ = hs.systems.load(system)
nq, amask = sys_.nq, torch.tensor(sys_.angle_mask)
train, _ = train_val_split(sample_transitions(sys_, 1024, 0), 0.1, 0)
torch.manual_seed(0)
# the tanh Cholesky network mass="learned" built when this trial ran (before qnet="gram")
paper_mass = CholeskyMassMatrixNet(nq, paper_widths(system)[0], "tanh")
model = hs.from_urdf(
    sys_, mass=paper_mass, potential="known", input="known", dissipation="zero"
).double()
per = _periodic(inputs == "periodic", sys_.angle_mask, nq)
model.mass = CholeskyMassMatrixNet(nq, (width,) * 3, diag_init=10.0, periodic=per).double()
calibrate(model, train)
mnet, true = model.mass, sys_.true_model
if inputs == "window":  # angles reduced into [-2π, 2π) before the normalisation
    period = 4 * math.pi

    def _reduced(self, x, _orig=MLP._normalize_in):
        return _orig(self, torch.where(amask, x - period * torch.round(x / period), x))

    mnet.net._normalize_in = types.MethodType(_reduced, mnet.net)
q = train.x[:, :nq].double()
Mt = true.mass.mass_matrix(q).detach()
with torch.no_grad():  # start at the true diagonal's size
    d = torch.diagonal(mnet.cholesky(q), dim1=-2, dim2=-1).abs().mean(0)
    mnet.set_row_scale(mnet.row_scale * torch.diagonal(Mt, dim1=-2, dim2=-1).mean(0).sqrt() / d)
opt = torch.optim.AdamW(mnet.parameters(), lr=1e-3, weight_decay=1e-6, amsgrad=True)
g = torch.Generator().manual_seed(0)
steps = 8000
for it in range(steps):
    if it == steps // 2:
        for group in opt.param_groups:
            group["lr"] *= 0.5
    idx = torch.randint(len(q), (256,), generator=g)
    loss = ((mnet.mass_matrix(q[idx]) - Mt[idx]) ** 2).sum((-1, -2)).mean() / (Mt**2).sum(
        (-1, -2)
    ).mean()
    opt.zero_grad()
    loss.backward()
    opt.step()
qt = (torch.rand(8192, nq, generator=g, dtype=torch.float64) * 4 - 2) * math.pi
vt = (torch.rand(8192, nq, generator=g, dtype=torch.float64) * 4 - 2) * math.pi
with torch.no_grad():
    Mtt, Ct = true.mass.mass_matrix(qt), true.mass.coriolis_force(qt, vt)
    rel_m = ((mnet.mass_matrix(qt) - Mtt) ** 2).sum((-1, -2)).mean() / (Mtt**2).sum((-1, -2)).mean()
    rel_c = ((mnet.coriolis_force(qt, vt) - Ct) ** 2).sum(-1).mean() / (Ct**2).sum(-1).mean()
test = paper_test_set(sys_, 8192)
e = one_step_errors(model, test)
se = (e * e).sum(-1)
edge = (2 * math.pi - test.x[:, :nq].abs())[:, amask].min(-1).values < 0.35
out = {
    "system": system,
    "width": width,
    "inputs": inputs,
    "rel_M": float(rel_m),
    "rel_C": float(rel_c),
    "test": float(se.mean()),
    "edge_share": float(se[edge].sum() / se.sum()),
}
print(json.dumps(out), flush=True)
with open("supervised.jsonl", "a") as f:
    f.write(json.dumps(out) + "\n")

"""How well does a Gram mass network learn the Panda arm's M(q) by regression?

Usage: ``python panda_supervised.py KIND WIDTH READOUT_SCALE``: ``KIND`` ``dense`` (one
factor of all angles, ``qnet="gram"``'s network) or ``tree`` (the factor shaped by the joint
tree, ``qnet="tree"``'s; ``WIDTH`` sinusoids per body), the read-out started at PyTorch's
initialisation times ``READOUT_SCALE``. Row scale from the data (the mean diagonal of the
true M), fitted to the true M at 1024 positions within 1 rad of a working pose (AdamW lr
1e-3 halved at half, weight decay 1e-6, amsgrad, batch 256, 4000 steps). Prints the
relative squared errors of M and of the Coriolis force C q̇ on 4096 fresh positions near
the pose (|q̇| < 2 rad/s). Appends to ``panda_supervised.jsonl``.
"""

import json
import sys
import tempfile
import time
from pathlib import Path

import torch

import hybridsmm as hs
from hybridsmm.components import GramMassMatrixNet
from hybridsmm.urdf_tools import lock_joints

torch.set_num_threads(1)
kind, width, scale = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
N, STEPS = 1024, 4000
Q0 = torch.tensor([0.0, -0.3, 0.0, -1.8, 0.0, 1.6, 0.8], dtype=torch.float64)
urdf = Path(tempfile.mkdtemp()) / "panda_arm.urdf"  # the edited URDF, outside the repository
src = hs.systems.example_robot_urdf("panda_description/urdf/panda.urdf")
lock_joints(src, urdf, ["panda_finger_joint1", "panda_finger_joint2"])  # 7 joints
system = hs.systems.from_urdf(urdf, name="panda_arm")
true, nq = system.true_model, system.nq
g = torch.Generator().manual_seed(0)
q = Q0 + (torch.rand(N, nq, generator=g, dtype=torch.float64) * 2 - 1)
Mt = true.mass.mass_matrix(q).detach()
torch.manual_seed(0)
net = GramMassMatrixNet(
    nq,
    width,
    radians=system.angle_mask,
    invariant=system.base_joint_mask,
    parents=system.joint_parents if kind == "tree" else None,
    readout_scale=scale,
).double()
net.set_row_scale(Mt.diagonal(dim1=-2, dim2=-1).mean(0).sqrt())
opt = torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=1e-6, amsgrad=True)
t0 = time.perf_counter()
for it in range(STEPS):
    if it == STEPS // 2:
        for group in opt.param_groups:
            group["lr"] *= 0.5
    idx = torch.randperm(N, generator=g)[:256]
    err = (net.mass_matrix(q[idx]) - Mt[idx]) ** 2
    loss = err.sum((-1, -2)).mean() / (Mt[idx] ** 2).sum((-1, -2)).mean()
    opt.zero_grad()
    loss.backward()
    opt.step()
qt = Q0 + (torch.rand(4096, nq, generator=g, dtype=torch.float64) * 2 - 1)
vt = (torch.rand(4096, nq, generator=g, dtype=torch.float64) * 2 - 1) * 2.0
with torch.no_grad():
    Mtt, Ct = true.mass.mass_matrix(qt), true.mass.coriolis_force(qt, vt)
    rel = lambda a, b, d: float(((a - b) ** 2).sum(d).mean() / (b**2).sum(d).mean())  # noqa: E731
    out = {
        "kind": kind,
        "width": width,
        "readout_scale": scale,
        "train_rel_M": rel(net.mass_matrix(q), Mt, (-1, -2)),
        "rel_M": rel(net.mass_matrix(qt), Mtt, (-1, -2)),
        "rel_C": rel(net.coriolis_force(qt, vt), Ct, -1),
        "s": round(time.perf_counter() - t0),
    }
print(json.dumps(out), flush=True)
with open(Path(__file__).parent / "panda_supervised.jsonl", "a") as f:
    f.write(json.dumps(out) + "\n")

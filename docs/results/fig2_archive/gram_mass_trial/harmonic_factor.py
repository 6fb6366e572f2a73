"""The screening prototype of ``hybridsmm.components.GramMassMatrixNet`` (2026-12-24).

``M(q) = S Aᵀ A S + eps I`` with ``A = C0 + W sin(K θ + b)`` (``rank × nq``), ``θ`` the
non-base angles in radians, ``K`` integer at the start (random in {-1, 0, 1}, trained
unless fixed), ``S = diag(colscale)`` the calibrated size. The library class is the same
form written on ``MLP`` (input normalisation, radians columns, base joints left out).
"""

import math

import torch
from torch import nn

from hybridsmm.components.mass_matrix import MassMatrix


class HarmonicMass(MassMatrix):
    def __init__(self, nq, cols, width=64, rank=None, k=1, colscale=None, learn_k=True, eps=1e-9):
        super().__init__()
        self.nq, self.rank, self.eps = nq, rank or nq, eps
        self.register_buffer("cols", torch.tensor(cols, dtype=torch.long))
        K = torch.randint(-k, k + 1, (width, len(cols))).double()
        if learn_k:
            self.K = nn.Parameter(K)
        else:
            self.register_buffer("K", K)
        self.b = nn.Parameter((torch.rand(width, dtype=torch.float64) * 2 - 1) * math.pi)
        bound = 1 / math.sqrt(width)
        w = (torch.rand(self.rank * nq, width, dtype=torch.float64) * 2 - 1) * bound
        self.W = nn.Parameter(w)
        c0 = torch.zeros(self.rank, nq, dtype=torch.float64)
        c0[:nq, :nq] = torch.eye(nq)
        self.C0 = nn.Parameter(c0.reshape(-1))
        s = torch.ones(nq) if colscale is None else colscale
        self.register_buffer("colscale", s.double())

    def _factors(self, q, v=None):
        ph = q[..., self.cols] @ self.K.T + self.b
        A = (torch.sin(ph) @ self.W.T + self.C0).reshape(*q.shape[:-1], self.rank, self.nq)
        if v is None:
            return A * self.colscale, None, None
        g = torch.cos(ph)
        Ad = ((g * (v[..., self.cols] @ self.K.T)) @ self.W.T).reshape(A.shape)
        return A * self.colscale, Ad * self.colscale, g

    def mass_matrix(self, q):
        A = self._factors(q)[0]
        return A.transpose(-1, -2) @ A + self.eps * torch.eye(self.nq, dtype=q.dtype)

    def coriolis_force(self, q, v):  # closed form, checked against autograd to 1e-13
        A, Ad, g = self._factors(q, v)
        y = (A @ v.unsqueeze(-1)).squeeze(-1)
        Mdv = (Ad.transpose(-1, -2) @ y.unsqueeze(-1)).squeeze(-1) + (
            A.transpose(-1, -2) @ (Ad @ v.unsqueeze(-1))
        ).squeeze(-1)
        outer = (y.unsqueeze(-1) * (self.colscale * v).unsqueeze(-2)).flatten(-2)
        dT = (g * (outer @ self.W)) @ self.K
        return Mdv - torch.zeros_like(v).index_add(v.dim() - 1, self.cols, dT)

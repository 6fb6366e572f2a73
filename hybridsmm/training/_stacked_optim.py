r"""Private: the optimiser arithmetic of :class:`~hybridsmm.training.Trainer` on stacked parameters.

Parameters of ``E`` independent models are stacked along a leading axis ``(E, ...)``;
these helpers apply ``torch.nn.utils.clip_grad_norm_`` and ``torch.optim.AdamW`` (amsgrad)
to every row as if it were its own model: one norm, one step count and one optimiser
state per row, and rows that skip a step left untouched. Used by
:class:`~hybridsmm.training.BatchedTrainer`; tests compare them with torch's row by row.
"""

from __future__ import annotations

import torch

__all__ = ["StackedAdamW", "clip_grad_norm_rows_"]

# torch.optim.AdamW's defaults, which Trainer uses
_BETA1, _BETA2, _EPS = 0.9, 0.999, 1e-8
# clip_grad_norm_'s guard: coefficient max_norm / (norm + 1e-6)
_CLIP_EPS = 1e-6


class StackedAdamW:
    r"""AdamW with AMSGrad on stacked parameters ``(E, ...)``, one state per model.

    The update is ``torch.optim.AdamW``'s, op for op (decoupled weight decay
    :math:`\theta \leftarrow (1 - \eta\lambda)\theta`, :math:`m \leftarrow
    \mathrm{lerp}(m, g, 1 - \beta_1)`, :math:`v \leftarrow \beta_2 v + (1-\beta_2) g^2`,
    :math:`\hat v = \max(\hat v, v)`, :math:`\theta \leftarrow \theta - \frac{\eta}{1 -
    \beta_1^t} \frac{m}{\sqrt{\hat v}/\sqrt{1-\beta_2^t} + \epsilon}`), with a step count
    :math:`t` per model; rows not in ``rows`` keep their parameters and state.
    """

    def __init__(self, params: list[torch.Tensor], weight_decay: float, amsgrad: bool):
        self.weight_decay, self.amsgrad = weight_decay, amsgrad
        self.m = [torch.zeros_like(p) for p in params]
        self.v = [torch.zeros_like(p) for p in params]
        self.vmax = [torch.zeros_like(p) for p in params] if amsgrad else None
        self.steps = [0] * params[0].shape[0]

    def select(self, keep: torch.Tensor) -> None:
        """Keep only the models (rows) ``keep``."""
        self.m = [t[keep] for t in self.m]
        self.v = [t[keep] for t in self.v]
        if self.vmax is not None:
            self.vmax = [t[keep] for t in self.vmax]
        self.steps = [self.steps[i] for i in keep.tolist()]

    def step(self, params: list[torch.Tensor], grads: list[torch.Tensor], lr: float, ok) -> None:
        """Update in place the rows where ``ok`` (a ``(E,)`` bool list) holds."""
        skip = [i for i, good in enumerate(ok) if not good]
        saved = None
        if skip:  # rows that must not change: restore them after the (stacked) update
            idx = torch.tensor(skip)
            state = [params, self.m, self.v] + ([self.vmax] if self.vmax is not None else [])
            saved = [[t[idx].clone() for t in group] for group in state]
        t_new = {self.steps[i] + 1 for i, good in enumerate(ok) if good}
        if len(t_new) == 1:  # the usual case: one step count, python-float coefficients
            t = t_new.pop()
            step_size = (lr / (1 - _BETA1**t)) * -1
            bc2_sqrt = (1 - _BETA2**t) ** 0.5
        else:  # after skipped steps: coefficients per row
            ts = [self.steps[i] + 1 for i in range(len(ok))]
            f64 = torch.float64  # python floats are doubles: keep every bit
            step_size = torch.tensor([(lr / (1 - _BETA1**t)) * -1 for t in ts], dtype=f64)
            bc2_sqrt = torch.tensor([(1 - _BETA2**t) ** 0.5 for t in ts], dtype=f64)
        for k, (p, g) in enumerate(zip(params, grads, strict=True)):
            if self.weight_decay != 0:
                p.mul_(1 - lr * self.weight_decay)
            m, v = self.m[k], self.v[k]
            m.lerp_(g, 1 - _BETA1)
            v.mul_(_BETA2).addcmul_(g, g, value=1 - _BETA2)
            if self.vmax is not None:
                torch.maximum(self.vmax[k], v, out=self.vmax[k])
                denom = self.vmax[k].sqrt()
            else:
                denom = v.sqrt()
            if isinstance(step_size, float):
                denom.div_(bc2_sqrt).add_(_EPS)
                p.addcdiv_(m, denom, value=step_size)
            else:
                shape = (-1,) + (1,) * (p.ndim - 1)
                denom.div_(bc2_sqrt.to(p).view(shape)).add_(_EPS)
                p.add_(step_size.to(p).view(shape) * (m / denom))
        if saved is not None:
            for group, rows in zip(state, saved, strict=True):
                for t, r in zip(group, rows, strict=True):
                    t[idx] = r
        self.steps = [s + 1 if good else s for s, good in zip(self.steps, ok, strict=True)]


def clip_grad_norm_rows_(grads: list[torch.Tensor], max_norm: float) -> torch.Tensor:
    r"""``clip_grad_norm_`` per model on stacked gradients ``(E, ...)``, in place:
    :math:`g_e \leftarrow g_e \min(1, c / (\|g_e\|_2 + 10^{-6}))` with the norm over model
    :math:`e`'s parameters only. Returns ``(E,)`` bools: the norm was finite."""
    norms = torch.stack([torch.linalg.vector_norm(g.flatten(1), 2, dim=1) for g in grads], 1)
    total = torch.linalg.vector_norm(norms, 2, dim=1)
    coef = torch.clamp(max_norm / (total + _CLIP_EPS), max=1.0)
    for g in grads:
        g.mul_(coef.view((-1,) + (1,) * (g.ndim - 1)))
    return torch.isfinite(total)

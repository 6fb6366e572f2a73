"""A plain MLP that can also return its input Jacobian in the same pass.

The Jacobian is propagated forward through the layers,
:math:`J_{l} = \\mathrm{diag}(\\sigma'(z_l))\\, W_l J_{l-1}`, :math:`J_0 = I`, which is what
the structured components need (∂L/∂q for the Coriolis term, ∂V/∂q for the potential)
without ``autograd.grad(create_graph=True)``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from ..exceptions import ShapeError, UnknownNameError

ACTIVATIONS = ("tanh", "softplus", "sigmoid", "relu")


def _act(name: str, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Activation value and derivative at pre-activation ``z``."""
    if name == "tanh":
        h = torch.tanh(z)
        return h, 1.0 - h * h
    if name == "softplus":
        return nn.functional.softplus(z), torch.sigmoid(z)
    if name == "sigmoid":
        h = torch.sigmoid(z)
        return h, h * (1.0 - h)
    h = torch.relu(z)
    return h, (z > 0).to(z.dtype)


def periodic_inputs(periodic: Sequence[bool] | None, nq: int, extra: int = 0) -> list[bool] | None:
    """An MLP ``periodic`` mask for inputs ``[q (nq), extra non-angular inputs]`` from a
    ``(nq,)`` mask over the coordinates (``None`` stays ``None``).

    Raises:
        ShapeError: if the mask does not have ``nq`` entries.
    """
    if periodic is None:
        return None
    mask = [bool(p) for p in periodic]
    if len(mask) != nq:
        raise ShapeError(
            f"periodic mask has {len(mask)} entries for nq={nq} coordinates; pass one bool "
            "per coordinate (True for angles), e.g. system.angle_mask"
        )
    return mask + [False] * extra


class MLP(nn.Module):
    """Fully connected network ``in_features -> hidden... -> out_features``.

    Args:
        in_features: input size.
        out_features: output size.
        hidden: widths of the hidden layers, e.g. ``(32, 32, 32)``.
        activation: one of ``"tanh"`` (default, as in the paper), ``"softplus"``,
            ``"sigmoid"``, ``"relu"``.
        zero_last: initialise the last layer to zero (for residual terms that start at 0).
        periodic: optional ``(in_features,)`` mask of inputs that are angles [rad]; each is
            fed to the first layer as :math:`(\\cos x_i, \\sin x_i)`, so the network is
            :math:`2\\pi`-periodic in it (smooth across :math:`\\pm\\pi`, unlike wrapping).
            The Jacobian and gradient methods return derivatives with respect to ``x``
            itself (the embedding's chain rule included).
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        hidden: Sequence[int] = (32, 32, 32),
        activation: str = "tanh",
        zero_last: bool = False,
        periodic: Sequence[bool] | None = None,
    ):
        super().__init__()
        if activation not in ACTIVATIONS:
            raise UnknownNameError(
                f"unknown activation {activation!r}; valid ones: {list(ACTIVATIONS)}"
            )
        mask = [False] * in_features if periodic is None else [bool(p) for p in periodic]
        if len(mask) != in_features:
            raise ShapeError(
                f"periodic mask has {len(mask)} entries for {in_features} inputs; pass one "
                "bool per input"
            )
        self.periodic = tuple(mask)
        n_per = sum(mask)
        # features: [non-periodic inputs, cos(periodic), sin(periodic)]
        lin = [i for i, m in enumerate(mask) if not m]
        per = [i for i, m in enumerate(mask) if m]
        self.register_buffer("_lin_idx", torch.tensor(lin, dtype=torch.long), persistent=False)
        self.register_buffer("_per_idx", torch.tensor(per, dtype=torch.long), persistent=False)
        widths = [in_features + n_per, *hidden, out_features]
        self.layers = nn.ModuleList(
            nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:], strict=True)
        )
        self.activation = activation
        self.in_features, self.out_features = in_features, out_features
        if zero_last:
            nn.init.zeros_(self.layers[-1].weight)
            nn.init.zeros_(self.layers[-1].bias)

    def _embed(self, x: torch.Tensor) -> torch.Tensor:
        """First-layer features ``(..., in + n_periodic)`` of inputs ``x (..., in)``."""
        if not self._per_idx.numel():
            return x
        xp = x[..., self._per_idx]
        return torch.cat([x[..., self._lin_idx], torch.cos(xp), torch.sin(xp)], -1)

    def _to_input(self, x: torch.Tensor, G: torch.Tensor) -> torch.Tensor:
        r"""Chain rows indexed by the first-layer features back to the inputs:
        :math:`(\partial \phi/\partial x)^\top G`, ``G (..., features, k) -> (..., in, k)``
        (``G`` itself when no input is periodic)."""
        if not self._per_idx.numel():
            return G
        nl, n_per = self._lin_idx.numel(), self._per_idx.numel()
        xp = x[..., self._per_idx].unsqueeze(-1)  # (..., p, 1)
        rows_per = (
            -torch.sin(xp) * G[..., nl : nl + n_per, :] + torch.cos(xp) * G[..., nl + n_per :, :]
        )
        batch = torch.broadcast_shapes(x.shape[:-1], G.shape[:-2])
        out = rows_per.new_zeros(*batch, self.in_features, G.shape[-1])
        out[..., self._per_idx, :] = rows_per
        if nl:
            out[..., self._lin_idx, :] = G[..., :nl, :]
        return out

    def _first_layer_t(self, x: torch.Tensor, W: torch.Tensor) -> torch.Tensor:
        r""":math:`(\partial \phi/\partial x)^\top W^\top`, ``(..., in, out)``, for the first
        layer's weight ``W (out, features)``."""
        return self._to_input(x, W.T)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(..., in_features) -> (..., out_features)``."""
        h = self._embed(x)
        for layer in self.layers[:-1]:
            h, _ = _act(self.activation, layer(h))
        return self.layers[-1](h)

    def forward_jacobian(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Output and input Jacobian.

        Returns:
            ``y (..., out)`` and ``J = ∂y/∂x (..., out, in)`` (a transposed view of
            :meth:`forward_jacobian_t`'s result).
        """
        y, Jt = self.forward_jacobian_t(x)
        return y, Jt.transpose(-1, -2)

    def forward_jacobian_t(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        r"""Output and *transposed* input Jacobian :math:`J^\top = (\partial y/\partial x)^\top`.

        Propagated as :math:`J_l^\top = J_{l-1}^\top W_l^\top \mathrm{diag}(\sigma'(z_l))`:
        with the input dimension in front, each layer is one matrix product over the
        flattened batch (no broadcast copies of :math:`W_l`).

        Returns:
            ``y (..., out)`` and ``Jᵀ (..., in, out)``.
        """
        h = self._embed(x)
        Jt = None  # None: not started (the first layer applies the embedding's Jacobian)
        for layer in self.layers[:-1]:
            h, dh = _act(self.activation, layer(h))
            WJ = self._first_layer_t(x, layer.weight) if Jt is None else Jt @ layer.weight.T
            Jt = WJ * dh.unsqueeze(-2)
        last = self.layers[-1]
        y = last(h)
        if Jt is None:
            Jt = self._first_layer_t(x, last.weight)
            Jt = Jt.expand(*x.shape[:-1], self.in_features, self.out_features)
        else:
            Jt = Jt @ last.weight.T
        return y, Jt

    def forward_gradient(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        r"""Output and input gradient of a scalar network (``out_features == 1``).

        One reverse sweep written out in the forward graph (so it is differentiable by
        ordinary first-order autograd):
        :math:`g_L = w_{out}`, :math:`g_{l-1} = (g_l \odot \sigma'(z_l)) W_l`. It costs one
        vector per layer where :meth:`forward_jacobian` propagates one per input.

        Returns:
            ``y (..., 1)`` and ``∂y/∂x (..., in)``.
        """
        if self.out_features != 1:
            raise ShapeError(
                f"forward_gradient needs a scalar network, out_features={self.out_features}; "
                "use forward_jacobian"
            )
        h, slopes = self._embed(x), []
        for layer in self.layers[:-1]:
            h, dh = _act(self.activation, layer(h))
            slopes.append(dh)
        last = self.layers[-1]
        y = last(h)
        g = last.weight[0]
        for layer, dh in zip(reversed(self.layers[:-1]), reversed(slopes), strict=True):
            g = (g * dh) @ layer.weight
        if not slopes:
            g = g.expand(*x.shape[:-1], g.shape[-1])
        return y, self._to_input(x, g.unsqueeze(-1)).squeeze(-1)

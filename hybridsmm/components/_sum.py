r"""One sum for every term kind: :math:`T = \sum_i T_i` (known term + learned residual).

Each quantity a term kind exposes is linear in the term, so the sum of components is the
component whose quantities are the sums of the terms' quantities: :math:`M` and
:math:`C\dot q` (:math:`C` is linear in :math:`M`), :math:`V` and :math:`\nabla V`,
:math:`B` (hence :math:`Bu`), :math:`\tilde F`. A kind's sum is therefore declared, not
written: it names its contract and the methods that add up (:func:`summed`); what the
contract derives from them (Cholesky factor, kinetic energy, :math:`Bu`) follows.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

from torch import nn

from ..exceptions import ShapeError


class TermSum(nn.Module):
    r"""Sum :math:`\sum_i T_i` of components of one kind.

    Each quantity a term kind exposes is linear in the term (:math:`M` and
    :math:`C\dot q`, :math:`V` and :math:`\nabla V`, :math:`B`, :math:`\tilde F`), so a
    kind's sum derives from this class and from the kind's contract, names the contract,
    and declares the methods that add up with :func:`summed`; what the contract derives
    from them (Cholesky factor, kinetic energy, :math:`Bu`) follows. The four sums of the
    library are declared so (:class:`~hybridsmm.components.MassMatrixSum`,
    :class:`~hybridsmm.components.PotentialSum`,
    :class:`~hybridsmm.components.InputMatrixSum`,
    :class:`~hybridsmm.components.DissipationSum`).

    Args:
        *terms: components of the kind ``contract``, agreeing on the dimensions ``dims``.

    Attributes:
        terms: the components, a :class:`torch.nn.ModuleList`.

    Raises:
        ShapeError: no term, a term of another kind, or terms that disagree on ``dims``.
    """

    #: the term kind (abstract base class) every term must be an instance of
    contract: ClassVar[type[nn.Module]]
    #: the dimension attributes the terms share (copied onto the sum)
    dims: ClassVar[tuple[str, ...]] = ("nq",)

    def __init__(self, *terms: nn.Module):
        super().__init__()
        kind = self.contract.__name__
        if not terms:
            raise ShapeError(f"{type(self).__name__} needs at least one {kind} term")
        wrong = [type(t).__name__ for t in terms if not isinstance(t, self.contract)]
        if wrong:
            raise ShapeError(f"{type(self).__name__} sums {kind} terms; got {wrong}")
        sizes = [tuple(getattr(t, d) for d in self.dims) for t in terms]
        if len(set(sizes)) != 1:
            shown = [s[0] if len(s) == 1 else s for s in sizes]
            raise ShapeError(f"{kind} terms disagree on {', '.join(self.dims)}: {shown}")
        self.terms = nn.ModuleList(terms)
        for name, size in zip(self.dims, sizes[0], strict=True):
            setattr(self, name, size)


def summed(method: str) -> Callable:
    """The method ``method`` of a :class:`TermSum`: ``Σ_i terms[i].method(*args)``."""

    def total(self, *args):
        return sum(getattr(t, method)(*args) for t in self.terms)

    total.__name__ = total.__qualname__ = method
    total.__doc__ = f"Sum over the terms of their ``{method}``."
    return total

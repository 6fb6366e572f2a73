"""SMM components, one module per term of

.. math::  M(q)\\ddot q + C(q,\\dot q)\\dot q + \\nabla V(q) = \\tilde F(q,\\dot q) + B(q) u
"""

from ._mlp import MLP, periodic_inputs
from ._sum import TermSum, summed
from .dissipation import (
    DEFAULT_DISSIPATION_FORM,
    DISSIPATION_FORMS,
    PASSIVE_ZERO_INIT,
    Dissipation,
    DissipationNet,
    DissipationSum,
    JointFriction,
    ZeroDissipation,
    check_dissipation_form,
)
from .force import ControlAffineForce, ForceNet, GeneralizedForce
from .input_matrix import (
    ConstantInputMatrix,
    InputMatrix,
    InputMatrixNet,
    InputMatrixSum,
    SelectionInputMatrix,
)
from .mass_matrix import (
    CholeskyMassMatrixNet,
    ConstantMassMatrix,
    GramMassMatrixNet,
    MassMatrix,
    MassMatrixSum,
    PinocchioMassMatrix,
    coriolis_force_autograd,
)
from .physical import (
    ArmatureMassMatrix,
    InertialParameters,
    JointArmature,
    PhysicalMassMatrix,
    PhysicalPotential,
)
from .potential import PinocchioPotential, Potential, PotentialNet, PotentialSum, ZeroPotential

__all__ = [
    "MLP",
    "periodic_inputs",
    "TermSum",
    "summed",
    "MassMatrix",
    "CholeskyMassMatrixNet",
    "GramMassMatrixNet",
    "PinocchioMassMatrix",
    "ConstantMassMatrix",
    "MassMatrixSum",
    "coriolis_force_autograd",
    "Potential",
    "PotentialNet",
    "PinocchioPotential",
    "ZeroPotential",
    "PotentialSum",
    "InputMatrix",
    "InputMatrixNet",
    "SelectionInputMatrix",
    "ConstantInputMatrix",
    "InputMatrixSum",
    "Dissipation",
    "DissipationNet",
    "DISSIPATION_FORMS",
    "DEFAULT_DISSIPATION_FORM",
    "PASSIVE_ZERO_INIT",
    "check_dissipation_form",
    "JointFriction",
    "ZeroDissipation",
    "DissipationSum",
    "GeneralizedForce",
    "ForceNet",
    "ControlAffineForce",
    "InertialParameters",
    "JointArmature",
    "ArmatureMassMatrix",
    "PhysicalMassMatrix",
    "PhysicalPotential",
]

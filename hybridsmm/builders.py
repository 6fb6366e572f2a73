"""One-line model builders: choose, per term, what is known (from the URDF) and what is learned.

>>> import hybridsmm as hs
>>> sys = hs.systems.load("furuta", "friction")
>>> prior = hs.from_urdf(sys, mass="known", potential="known", input="known",
...                      dissipation="learned")          # rigid body known, friction learned
>>> smmc = hs.build_model("smmc", sys)                      # fully black-box SMM-C
>>> bbnn = hs.build_model("bbnn", sys)                      # the paper's BBNN

Term options:

===============  =====================================================================
term             options
===============  =====================================================================
``mass``         ``known`` (Pinocchio CRBA), ``learned`` (the SMM-C's mass network of
                 ``qnet``, by default a Gram matrix),
                 ``known+residual`` (Pinocchio + learned PSD correction)
``potential``    ``known`` (Pinocchio gravity), ``learned`` (MLP), ``zero``,
                 ``known+residual``
``input``        ``known`` (the actuated joints through their gears,
                 :math:`B = S\\,\\mathrm{diag}(G)`, :math:`G` from ``<mechanicalReduction>``),
                 ``gear`` (the same with learnable gears, started from the data),
                 ``learned`` (MLP), ``known+residual``
``dissipation``  ``zero``, ``known`` (URDF ``<dynamics>`` friction, fixed),
                 ``friction`` (viscous + Coulomb, learnable, initialised from the URDF),
                 ``friction_from_data`` (the same, started from the data),
                 ``learned`` (MLP), ``known+residual``, ``friction+residual``
any term         a module of its kind (``MassMatrix``, ``Potential``, ``InputMatrix``,
                 ``Dissipation``), used as given
``armature``     ``None`` (no armature term), numbers (known: Pinocchio's
                 ``model.armature``, fused ABA), ``learnable`` (positive, started from
                 the data), or a :class:`~hybridsmm.components.physical.JointArmature` (e.g.
                 learnable from a prior)
===============  =====================================================================

"Started from the data": :func:`hybridsmm.scaling.calibrate` (run by the trainers before
the first epoch) fits the learnable gears, armature and friction coefficients of such a
model to the training data by linear least squares, since the manipulator equation is
linear in them; training then refines them with the rest.
"""

from __future__ import annotations

import copy
import inspect
import logging
from collections.abc import Callable, Mapping, Sequence

from .components import (
    DEFAULT_DISSIPATION_FORM,
    ArmatureMassMatrix,
    CholeskyMassMatrixNet,
    Dissipation,
    DissipationNet,
    DissipationSum,
    ForceNet,
    GramMassMatrixNet,
    InputMatrix,
    InputMatrixNet,
    InputMatrixSum,
    JointArmature,
    JointFriction,
    MassMatrix,
    MassMatrixSum,
    PinocchioMassMatrix,
    PinocchioPotential,
    Potential,
    PotentialNet,
    PotentialSum,
    ZeroDissipation,
    ZeroPotential,
    check_dissipation_form,
)
from .components.physical import InertialParameters, PhysicalMassMatrix, PhysicalPotential
from .exceptions import InvalidValueError, ShapeError, UnknownNameError
from .models import BlackBoxModel, DynamicsModel, StructuredMechanicalModel
from .protocol import paper_widths
from .systems import System, from_source
from .systems import load as load_system

__all__ = [
    "smmc",
    "smm",
    "bbnn",
    "from_urdf",
    "build_model",
    "construction_record",
    "build_from_record",
    "system_identity",
    "dissipation_form_of",
    "qnet_of",
    "check_qnet",
    "resolve_qnet",
    "TREE_MIN_DEPTH",
    "QNETS",
    "DEFAULT_QNET",
    "GRAM_SMALL_READOUT",
    "LEARNED_FORCE_KINDS",
    "MODEL_KINDS",
]


_log = logging.getLogger(__name__)

#: The choices of a fully learned SMM-C's configuration networks (M, V, B of q):
#: ``"gram_small"`` (default: a Gram mass matrix whose read-out starts at
#: :data:`GRAM_SMALL_READOUT`), ``"gram"`` (the same started at PyTorch's initialisation),
#: ``"tree"`` (the Gram mass matrix shaped by the kinematic tree), ``"fourier"``, ``"sin"``
#: or ``"paper"`` (the paper's tanh MLPs of all of q); see :func:`smmc`
QNETS = ("gram_small", "gram", "tree", "fourier", "sin", "paper", "auto")
#: the default of :data:`QNETS`
DEFAULT_QNET = "gram_small"
#: ``qnet="auto"`` picks ``"tree"`` for a kinematic tree with a chain of at least this many
#: joints from the world, else ``"gram_small"`` (:func:`resolve_qnet`): the tree-shaped
#: factor was 2x better than the dense one on the 7-joint Panda arm and not better on the
#: paper's robots, whose chains have two or three joints
TREE_MIN_DEPTH = 4
#: The initial read-out scale of ``qnet="gram_small"``, the factor on PyTorch's
#: initialisation of the Gram mass network's read-out weights
#: (``GramMassMatrixNet(readout_scale=...)``), so that :math:`M` starts within a few per
#: cent of the calibrated diagonal
GRAM_SMALL_READOUT = 0.1
#: ``qnet="fourier"``: the sinusoidal layer's angle frequencies start in {-1, 0, 1} per
#: radian, the frequency vectors of the terms of a revolute chain's M(q) and V(q)
FOURIER_HARMONICS = 1


def smmc(
    nq: int,
    nu: int,
    hidden: Sequence[int] = (32, 32, 32),
    activation: str = "tanh",
    angle_mask: Sequence[bool] | None = None,
    periodic: bool = False,
    dissipation_form: str = DEFAULT_DISSIPATION_FORM,
    base_mask: Sequence[bool] | None = None,
    qnet: str = DEFAULT_QNET,
    parents: Sequence[int] | None = None,
) -> StructuredMechanicalModel:
    """Fully black-box SMM-C: learned ``M``, MLP ``V``, MLP ``B``, MLP ``F̃`` (float64).

    Configuration networks (``qnet``). With ``"gram_small"`` (default) and ``"gram"`` the
    mass matrix is a Gram
    matrix :math:`M(q) = R\\,(A(q)^\\top A(q) + \\epsilon I)\\,R` of a factor that is one
    layer of ``hidden[0]`` harmonics of the joint angles and a linear read-out, ``6 nq``
    rows (:class:`~hybridsmm.components.GramMassMatrixNet`): the form every rigid-body
    tree's mass matrix has exactly, with six rows per body and products of
    :math:`\\cos\\theta_i, \\sin\\theta_i` to the first power in the factor. :math:`V` and
    :math:`B` are those of ``"fourier"``. This replaces the paper's deep Cholesky network
    of :math:`M` (a deviation from its widths for that one network): a Cholesky factor of
    trigonometric sums holds square roots and quotients of them, which a deep network fits
    from few samples only roughly, and the Coriolis term, from :math:`\\partial M/\\partial
    q` times :math:`\\dot q^2`, magnifies the misfit. Fitted by regression to the double
    cart-pole's true :math:`M` at 230 positions (2000 steps), the ``"fourier"`` network's
    Coriolis force was off by 27 % (RMS) on fresh states, the Gram factor's by 0.5 %.

    ``"gram_small"``, the default, is ``"gram"`` with the read-out's weights started at
    :data:`GRAM_SMALL_READOUT` times PyTorch's initialisation: with PyTorch's, the sinusoids
    add about :math:`n_q` times the identity to :math:`A^\\top A` at the start, so that
    :math:`M` starts dominated by random structure; with a tenth, a few per cent. In the
    Fig. 2 study it lowered the SMM-C's test error in 42 of 56 cells paired with
    ``"gram"``'s (up to 4.6×, most where the data are few) and raised it in 14, by 0.1–17 %
    (``docs/results/fig2_archive/tree_and_readout_trial``).

    ``"tree"`` is ``"gram_small"`` with the factor shaped by the kinematic tree (``parents``,
    which :func:`build_model` passes): one block of rows and ``hidden[0]`` sinusoids per
    body, seeing only the joints that move it
    (:class:`~hybridsmm.components.GramMassMatrixNet`, ``parents``). It knows the joint
    tree, nothing of the inertias, and matters on long chains: fitted by regression to the
    Panda arm's true :math:`M` at 1024 positions near a working pose (4000 steps), the
    dense factor's Coriolis force was off by 13 % (RMS) on fresh positions, the tree's by
    6.5 % (both with the small start; 50 % and 8 % with PyTorch's), and trained on 1024
    transitions the tree SMM-C's test error was 0.24 against ``"gram_small"``'s 0.47 (the
    BBNN's 1.15). On the paper's two- and three-joint robots it was not better than the
    dense factor.

    With ``"fourier"`` and ``"sin"``, the
    networks of :math:`q` alone (:math:`M`, :math:`V`, :math:`B`) start with a sinusoidal
    layer :math:`\\sin(W q + b)` when they see raw angles, and the mass network leaves out
    the coordinates of ``base_mask``:

    * a robot's :math:`M(q)` and :math:`V(q)` are trigonometric in its joint angles, which
      a tanh network of raw angles over the paper's :math:`[-2\\pi, 2\\pi]` fits only slowly
      (two periods of :math:`\\cos q`, and their derivatives for the Coriolis term); a
      sinusoidal layer holds them in a few units. Its weights on the angles are kept per
      radian (``MLP(radians=...)``), whatever the spread of the data. With ``"sin"`` they
      start at PyTorch's default initialisation per radian (of order one, random); with
      ``"fourier"`` at random integers in :math:`\\{-1, 0, 1\\}` per radian, and the biases
      uniform on :math:`[-\\pi, \\pi)` (``MLP(harmonics=1)``), so each unit starts as a
      harmonic :math:`\\sin(n^\\top\\theta + b)` of the joint angles. The entries of a
      revolute chain's :math:`M` and :math:`V` are sums of such harmonics with :math:`n \\in
      \\{-1, 0, 1\\}^{n_\\theta}` (the double cart-pole's :math:`M` holds
      :math:`\\cos\\theta_1`, :math:`\\cos\\theta_2`, :math:`\\cos(\\theta_1 + \\theta_2)`),
      which random frequencies of order one reach only after a long fit when :math:`M`
      depends on more than one angle. Both learn their frequencies: the network is not
      made periodic (that is ``periodic=True``);
    * the mass matrix of a fixed-base tree does not depend on the joints attached to the
      world (:attr:`~hybridsmm.systems.System.base_joint_mask`, which :func:`build_model`
      passes): moving one moves everything it carries rigidly. A network of all of
      :math:`q` has to learn that; this one has it exactly.

    ``"paper"`` is the paper's: tanh MLPs of all of :math:`q`. The measured effect is on
    the docs' results page.

    Initialisation: the Cholesky networks start at :math:`L(q) \\approx 10 I`
    (``diag_init=10``, the positive-definite counterpart of the authors' ``+10`` on the raw
    diagonal), the Gram factor at :math:`A \\approx [I; 0]`, and :math:`\\tilde F = 0`
    (zero last layer; the systems are frictionless and the authors' control-affine model
    had no :math:`\\tilde F` at all). Both are init-only: the model class is unchanged. With
    the default init (:math:`L \\approx 0.7 I`, random :math:`\\tilde F`) the Furuta SMM-C at
    N = 1024 (2000 epochs) reached test MSE 0.36–0.55, only ~4× below the BBNN; with this init
    0.05–0.12 (seeds 0, 1), and cartpole improved too (seed 0: 0.050 -> 0.008). See
    ``CholeskyMassMatrixNet(diag_init=...)``.

    Args:
        nq: number of coordinates.
        nu: number of inputs.
        hidden: widths of every network.
        activation: their activation.
        angle_mask: ``(nq,)`` True for angular coordinates (wrapped errors).
        periodic: feed the angular coordinates (``angle_mask``) to every network as
            ``(cos q_i, sin q_i)`` instead of raw ``q`` (the paper feeds raw ``q``). The
            networks are then 2π-periodic in the angles, as the true dynamics are (see
            ``examples/furuta_prior.py`` for its effect with little data).
        dissipation_form: form of :math:`\\tilde F`: ``"free"`` (default, the paper's
            :math:`\\mathrm{MLP}([q, \\dot q])`), ``"rest"`` (zero at rest) or ``"passive"``
            (:math:`-D(q, \\dot q)\\dot q`, :math:`D \\succeq 0`); see
            :class:`~hybridsmm.components.DissipationNet`.
        base_mask: ``(nq,)`` True for coordinates the mass matrix does not depend on (used
            with every ``qnet`` but ``"paper"``; ``None``: none known).
        qnet: ``"gram_small"``, ``"gram"``, ``"tree"``, ``"fourier"``, ``"sin"`` or
            ``"paper"``, see above; or ``"auto"``, the rule of the robot's structure
            (:func:`resolve_qnet`: ``"tree"`` on chains of :data:`TREE_MIN_DEPTH` joints or
            more, as the arms', ``"gram_small"`` on the paper's robots).
        parents: ``(nq,)`` the kinematic tree for ``qnet="tree"`` (the coordinate of each
            joint's parent joint, ``-1`` for the world; ``system.joint_parents``).

    Raises:
        UnknownNameError: an unknown ``qnet``.
        ShapeError: a ``base_mask``, ``angle_mask`` or ``parents`` of the wrong size.
        InvalidValueError: ``qnet="tree"`` without ``parents``, or ``parents`` that are not
            a tree.
    """
    qnet = resolve_qnet(qnet, parents)
    per = _periodic(periodic, angle_mask, nq)
    q_kw = _q_net_options(qnet, nq, per, angle_mask)
    mass = _learned_mass(qnet, nq, hidden, activation, q_kw, base_mask, parents)
    options = {
        **_network_record(nq, nu, hidden, activation, angle_mask, periodic),
        "dissipation_form": dissipation_form,
        "base_mask": _bools(base_mask),
        "qnet": qnet,
        "parents": _ints(parents),
    }
    model = StructuredMechanicalModel(
        mass,
        PotentialNet(nq, hidden, activation, **q_kw),
        input_matrix=InputMatrixNet(nq, nu, hidden, activation, **q_kw),
        dissipation=DissipationNet(
            nq, hidden, activation, zero_init=True, periodic=per, form=dissipation_form
        ),
        angle_mask=angle_mask,
    ).double()
    return _stamp(model, "smmc", options)


def _q_net_options(qnet: str, nq: int, per, angle_mask) -> dict:
    """Keyword arguments of a network of ``q`` alone (``V``, ``B``, a Cholesky ``M``) for
    ``qnet`` (one rule for :func:`smmc` and :func:`from_urdf`)."""
    q_kw: dict = {"periodic": per}
    if qnet != "paper" and per is None:  # raw angles: a sinusoidal first layer, weights per rad
        rad = [False] * nq if angle_mask is None else [bool(a) for a in angle_mask]
        if len(rad) != nq:
            raise ShapeError(f"angle_mask has {len(rad)} entries for nq={nq}")
        q_kw.update(first_activation="sin", radians=rad)
    if qnet in ("gram", "gram_small", "tree", "fourier"):  # recorded even where periodic
        q_kw["harmonics"] = FOURIER_HARMONICS
    return q_kw


def _learned_mass(qnet, nq, hidden, activation, q_kw, base_mask, parents) -> MassMatrix:
    """The learned mass matrix of ``qnet`` (``base_mask``: coordinates it leaves out, with
    every ``qnet`` but ``"paper"``; ``parents``: the joint tree of ``"tree"``); checks
    ``base_mask``'s size."""
    invariant = None if qnet == "paper" else base_mask
    if qnet == "tree" and parents is None:
        raise InvalidValueError(
            "qnet='tree' shapes the mass matrix by the kinematic tree: pass parents "
            "(system.joint_parents; build_model and from_urdf do), or use qnet='gram'"
        )
    if qnet in ("gram", "gram_small", "tree"):
        return GramMassMatrixNet(
            nq,
            hidden[0],
            periodic=q_kw["periodic"],
            radians=q_kw.get("radians"),
            harmonics=FOURIER_HARMONICS,
            invariant=invariant,
            parents=parents if qnet == "tree" else None,
            readout_scale=1.0 if qnet == "gram" else GRAM_SMALL_READOUT,
        )
    return CholeskyMassMatrixNet(
        nq, hidden, activation, diag_init=10.0, invariant=invariant, **q_kw
    )


def smm(
    nq: int,
    nu: int,
    hidden: Sequence[int] = (32, 32, 32),
    activation: str = "tanh",
    angle_mask: Sequence[bool] | None = None,
    periodic: bool = False,
    dissipation_form: str = DEFAULT_DISSIPATION_FORM,
) -> StructuredMechanicalModel:
    """General SMM: Cholesky-net ``M``, MLP ``V``, MLP ``F(q, q̇, u)`` (float64).

    ``periodic``: as in :func:`smmc`. ``dissipation_form``: ``"free"`` for the paper's
    :math:`F = f([q, \\dot q, u])`; otherwise (``"passive"``, ``"rest"``: a force with an
    input cannot be passive) :math:`F = f([q, \\dot q, u]) - f([q, 0, 0])`, zero at rest and
    unforced (:class:`~hybridsmm.components.ForceNet`).
    """
    check_dissipation_form(dissipation_form)
    per = _periodic(periodic, angle_mask, nq)
    options = {
        **_network_record(nq, nu, hidden, activation, angle_mask, periodic),
        "dissipation_form": dissipation_form,
    }
    model = StructuredMechanicalModel(
        CholeskyMassMatrixNet(nq, hidden, activation, periodic=per),
        PotentialNet(nq, hidden, activation, periodic=per),
        force=ForceNet(
            nq, nu, hidden, activation, periodic=per, vanish_at_rest=dissipation_form != "free"
        ),
        angle_mask=angle_mask,
    ).double()
    return _stamp(model, "smm", options)


def bbnn(
    nq: int,
    nu: int,
    hidden: Sequence[int] = (128, 128, 128),
    activation: str = "tanh",
    angle_mask: Sequence[bool] | None = None,
    periodic: bool = False,
) -> BlackBoxModel:
    """The paper's black-box network (float64); ``periodic`` as in :func:`smmc`."""
    per = _periodic(periodic, angle_mask, nq)
    model = BlackBoxModel(nq, nu, hidden, activation, angle_mask=angle_mask, periodic=per)
    options = _network_record(nq, nu, hidden, activation, angle_mask, periodic)
    return _stamp(model.double(), "bbnn", options)


def _tree_depth(parents: Sequence[int]) -> int:
    """Joints on the longest chain from the world of a tree given by parent indices."""
    depth: list[int] = []
    for p in parents:  # a parent comes before its children (Pinocchio's joint order)
        depth.append(1 if p < 0 else depth[p] + 1)
    return max(depth, default=0)


def resolve_qnet(qnet: str, parents: Sequence[int] | None) -> str:
    """The configuration networks ``qnet`` stands for on a robot with joint tree
    ``parents``: ``qnet`` itself, or for ``"auto"`` the rule of the system's structure,
    ``"tree"`` when a chain from the world has at least :data:`TREE_MIN_DEPTH` joints and
    ``"gram_small"`` otherwise (also without a tree).

    Raises:
        UnknownNameError: ``qnet`` not in :data:`QNETS`.
    """
    check_qnet(qnet)
    if qnet != "auto":
        return qnet
    if parents is None:
        return "gram_small"
    parents = [int(p) for p in parents]
    if any(p >= i for i, p in enumerate(parents)):
        return "gram_small"  # not in tree order: let the explicit networks refuse it
    return "tree" if _tree_depth(parents) >= TREE_MIN_DEPTH else "gram_small"


def check_qnet(qnet: str) -> str:
    """``qnet`` itself if it is one of :data:`QNETS`.

    Raises:
        UnknownNameError: any other value, listing the valid ones.
    """
    if qnet not in QNETS:
        raise UnknownNameError(f"unknown qnet {qnet!r}; valid: {list(QNETS)}")
    return qnet


def qnet_of(model) -> str | None:
    """Which configuration networks a model's learned mass matrix has: ``"gram"`` (a
    :class:`~hybridsmm.components.GramMassMatrixNet`), ``"gram_small"`` (one whose read-out
    started at :data:`GRAM_SMALL_READOUT`, as recorded in its state), ``"tree"`` (one with
    the joint tree) or, for a Cholesky network,
    ``"fourier"`` (integer first-layer frequencies), ``"sin"`` (a sinusoidal first layer or
    base joints left out) or ``"paper"`` (neither); ``None`` when it has no learned mass
    matrix (a BBNN, a URDF model, a URDF mass matrix with a learned residual)."""
    grams = [m for m in model.modules() if isinstance(m, GramMassMatrixNet)]
    if grams:
        if any(m.parents is not None for m in grams):
            return "tree"
        small = any(m.readout_scale == GRAM_SMALL_READOUT for m in grams)
        return "gram_small" if small else "gram"
    nets = [m.net for m in model.modules() if isinstance(m, CholeskyMassMatrixNet) and not m.psd]
    if not nets:  # a known mass matrix, or a known one plus a learned residual
        return None
    if any(n.harmonics is not None for n in nets):
        return "fourier"
    sin = any(n.first_activation == "sin" or any(n.ignore) for n in nets)
    return "sin" if sin else "paper"


def dissipation_form_of(model) -> str | None:
    """The form of the learned non-conservative force of ``model`` (``"passive"``,
    ``"rest"`` or ``"free"``; see :class:`~hybridsmm.components.DissipationNet`), or ``None``
    when it has none (a BBNN, a model of known terms only).

    Raises:
        InvalidValueError: networks of different forms in one model (not built here).
    """
    forms = set()
    for m in model.modules():
        if isinstance(m, DissipationNet):
            forms.add(m.form)
        elif isinstance(m, ForceNet):
            forms.add("rest" if m.vanish_at_rest else "free")
    if len(forms) > 1:
        raise InvalidValueError(f"model mixes dissipation forms {sorted(forms)}")
    return forms.pop() if forms else None


def _periodic(periodic: bool, angle_mask, nq: int) -> list[bool] | None:
    if not periodic:
        return None
    if angle_mask is None:
        raise InvalidValueError("periodic=True needs the angle_mask of the coordinates")
    mask = [bool(a) for a in angle_mask]
    if len(mask) != nq:
        raise ShapeError(f"angle_mask has {len(mask)} entries for nq={nq}")
    return mask


def _term(term: str, table: dict[str, Callable], choice, kind: type):
    """The module of option ``choice`` of ``table``, or ``choice`` itself if it is a module
    of ``kind``."""
    if isinstance(choice, kind):
        return choice
    factory = table.get(choice) if isinstance(choice, str) else None
    if factory is None:
        got = repr(choice) if isinstance(choice, str) else f"a {type(choice).__name__}"
        raise UnknownNameError(
            f"unknown option {got} for the {term} term; valid: {sorted(table)} or a {kind.__name__}"
        )
    return factory()


def from_urdf(
    system: System | str,
    mass: str | MassMatrix = "known",
    potential: str | Potential = "known",
    input: str | InputMatrix = "known",
    dissipation: str | Dissipation = "zero",
    hidden: Sequence[int] | None = None,
    activation: str = "tanh",
    variant: str = "paper",
    actuated: Sequence[str] | None = None,
    physical: str = "log_cholesky",
    periodic: bool = False,
    armature: str | float | Sequence[float] | JointArmature | None = None,
    dissipation_form: str = DEFAULT_DISSIPATION_FORM,
    qnet: str = DEFAULT_QNET,
    inertia_start: str = "urdf",
) -> StructuredMechanicalModel:
    """Compose an SMM-C from a URDF, choosing per term what is known and what is learned.

    Each term is an option of the module docstring's table or a module of that term's
    kind (:class:`~hybridsmm.components.MassMatrix`,
    :class:`~hybridsmm.components.Potential`, :class:`~hybridsmm.components.InputMatrix`,
    :class:`~hybridsmm.components.Dissipation`), used as given: the model holds that very
    module (converted to float64 in place; one module passed to two models is shared). The learned networks of
    :math:`q` alone (``mass="learned"``, the learned :math:`V` and :math:`B` and their
    residuals) are those of :func:`smmc` with the same ``qnet``: by default a Gram mass
    matrix and sinusoidal first layers, with the mass networks leaving out the robot's base
    joints (:attr:`~hybridsmm.systems.System.base_joint_mask`): a fully learned
    ``from_urdf`` model has the mass, potential and input networks of
    ``build_model("smmc", system)``.

    Args:
        system: a :class:`~hybridsmm.systems.System`, a bundled name, or a URDF path.
        mass: option of the mass-matrix term (module docstring table), or a module.
        potential: option of the potential term (module docstring table), or a module.
        input: option of the input-matrix term (module docstring table), or a module.
        dissipation: option of the dissipation term (module docstring table), or a module.
        hidden: widths of the learned terms (default: the paper's for this system).
        activation: activation of the learned terms (after a sinusoidal first layer where
            ``qnet`` has one; the Gram mass matrix has none).
        variant: variant when ``system`` is a bundled name.
        actuated: actuated joints when ``system`` is a name or path.
        physical: parameterization of the ``physical`` terms, ``"log_cholesky"`` (10
            parameters per body) or ``"scale"`` (one positive factor per body); see
            :class:`~hybridsmm.components.physical.InertialParameters`. ``mass`` and
            ``potential`` both ``physical`` share one set of parameters.
        periodic: the learned terms see angles as ``(cos q_i, sin q_i)`` (see :func:`smmc`).
        armature: joint armature (reflected rotor inertia) added to the URDF's mass matrix,
            :math:`M = M_{\\text{links}}(q) + \\mathrm{diag}(a)` (module docstring table);
            with ``mass="known"`` it goes through Pinocchio's ``model.armature`` so the model
            stays one fused ABA call.
        dissipation_form: form of the learned :math:`\\tilde F` (``dissipation`` options
            ``learned`` and ``*+residual``): ``"passive"``, ``"rest"`` or ``"free"``; see
            :class:`~hybridsmm.components.DissipationNet`. A residual on a known friction
            takes ``"rest"`` for ``"passive"``: a correction may have either sign.
        qnet: the learned networks of :math:`q`: ``"gram_small"`` (default), ``"gram"``,
            ``"tree"``,
            ``"fourier"``, ``"sin"`` or ``"paper"`` (the paper's tanh networks), as in
            :func:`smmc` (``"tree"`` with the URDF's joint tree). A
            learned residual on the URDF's mass matrix is a positive-semidefinite Cholesky
            network in every case (it starts at zero, which a Gram factor cannot).
        inertia_start: where the ``physical`` terms' inertial parameters start:
            ``"urdf"`` (the URDF's inertias) or ``"kinematic"`` (1 kg spheres on the links'
            segments, from the joints' offsets alone: the URDF's masses, centres of mass and
            inertias are not used; see
            :class:`~hybridsmm.components.physical.InertialParameters`).

    Returns:
        a float64 :class:`~hybridsmm.models.StructuredMechanicalModel`; known terms hold no
        learnable parameters, so a trainer fits only the learned ones.

    Raises:
        UnknownNameError: an unknown option or ``qnet``, listing the valid ones.
        InvalidValueError: ``armature`` with a mass term other than ``"known"``.
    """
    check_qnet(qnet)
    if not isinstance(system, System):
        system = load_system(system, variant=variant, actuated=actuated)
    robot, nq, nu = system.robot, system.nq, system.nu
    qnet = resolve_qnet(qnet, system.joint_parents)
    h = tuple(hidden) if hidden is not None else paper_widths(system.name)[0]
    per = _periodic(periodic, system.angle_mask, nq)
    q_kw = _q_net_options(qnet, nq, per, system.angle_mask)
    base = None if qnet == "paper" else system.base_joint_mask
    check_dissipation_form(dissipation_form)
    form = dissipation_form
    # a correction to a known friction may have either sign: not passive itself (the sum
    # should be), so it vanishes at rest and starts at exactly zero
    residual = "rest" if form == "passive" else form
    shared: list[InertialParameters] = []
    arm = _armature(armature, nq)
    if arm is not None and not (isinstance(mass, str) and mass == "known"):
        given = repr(mass) if isinstance(mass, str) else f"a {type(mass).__name__}"
        raise InvalidValueError(
            f"armature is added to the URDF's mass matrix: use it with mass='known', not {given}"
        )
    if arm is not None:  # M and V on one robot whose model holds the armature: fused ABA
        arm_mass = ArmatureMassMatrix(robot, arm)
        robot = arm_mass.robot

    def inertial() -> InertialParameters:  # one parameter set for M and V
        if not shared:
            shared.append(InertialParameters(robot, physical, start=inertia_start))
        return shared[0]

    masses = {
        "known": lambda: arm_mass if arm is not None else PinocchioMassMatrix(robot),
        "learned": lambda: _learned_mass(qnet, nq, h, activation, q_kw, base, system.joint_parents),
        "known+residual": lambda: MassMatrixSum(
            PinocchioMassMatrix(robot),
            CholeskyMassMatrixNet(nq, h, activation, psd=True, invariant=base, **q_kw),
        ),
        "physical": lambda: PhysicalMassMatrix(inertial()),
    }
    potentials = {
        "known": lambda: PinocchioPotential(robot),
        "learned": lambda: PotentialNet(nq, h, activation, **q_kw),
        "zero": lambda: ZeroPotential(nq),
        "known+residual": lambda: PotentialSum(
            PinocchioPotential(robot), _zero_potential_net(nq, h, activation, q_kw)
        ),
        "physical": lambda: PhysicalPotential(inertial()),
    }
    inputs = {
        "known": system.actuation_matrix,
        "gear": lambda: _from_data(system.actuation_matrix(learnable_gear=True)),
        "learned": lambda: InputMatrixNet(nq, nu, h, activation, **q_kw),
        "known+residual": lambda: InputMatrixSum(
            system.actuation_matrix(), _zero_input_net(nq, nu, h, activation, q_kw)
        ),
    }
    dissipations = {
        "zero": lambda: ZeroDissipation(nq),
        "known": lambda: JointFriction.from_robot(robot),
        "friction": lambda: JointFriction.from_robot(robot, learnable=True),
        "friction_from_data": lambda: _from_data(JointFriction.from_robot(robot, learnable=True)),
        "learned": lambda: DissipationNet(nq, h, activation, periodic=per, form=form),
        "known+residual": lambda: DissipationSum(
            JointFriction.from_robot(robot),
            DissipationNet(nq, h, activation, zero_init=True, periodic=per, form=residual),
        ),
        "friction+residual": lambda: DissipationSum(
            JointFriction.from_robot(robot, learnable=True),
            DissipationNet(nq, h, activation, zero_init=True, periodic=per, form=residual),
        ),
    }
    model = StructuredMechanicalModel(
        _term("mass", masses, mass, MassMatrix),
        _term("potential", potentials, potential, Potential),
        input_matrix=_term("input", inputs, input, InputMatrix),
        dissipation=_term("dissipation", dissipations, dissipation, Dissipation),
        angle_mask=system.angle_mask,
    ).double()
    terms = {"mass": mass, "potential": potential, "input": input, "dissipation": dissipation}
    modules = [k for k, v in terms.items() if not isinstance(v, str)]
    if modules:  # a module given by the caller: how it was built is not known here
        model.construction = None
        _log.debug("from_urdf: %s given as modules; the model has no construction record", modules)
        return model
    options = {
        **terms,
        "hidden": _ints(h),
        "activation": activation,
        "physical": physical,
        "periodic": bool(periodic),
        "armature": _armature_record(armature, arm),
        "dissipation_form": dissipation_form,
        "qnet": qnet,
        "inertia_start": inertia_start,
    }
    return _stamp(model, "from_urdf", options, system)


def _armature_record(armature, arm: JointArmature | None):
    """``armature`` in plain types: ``None``, ``"learnable"``, numbers, or (a
    :class:`~hybridsmm.components.physical.JointArmature` given) its values and kind."""
    if arm is None or isinstance(armature, str):
        return armature
    if isinstance(armature, Mapping):  # rebuilt from a record: the record as it was
        return {
            "values": [float(a) for a in armature["values"]],
            "learnable": bool(armature["learnable"]),
        }
    if isinstance(armature, JointArmature):
        return {
            "values": [float(a) for a in arm.values().detach()],
            "learnable": bool(arm.learnable),
        }
    return [float(a) for a in arm.values().detach()]


def _armature(armature, nq: int) -> JointArmature | None:
    if armature is None or isinstance(armature, JointArmature):
        return armature
    if isinstance(armature, Mapping):  # a construction record's JointArmature
        return JointArmature(nq, armature["values"], learnable=bool(armature["learnable"]))
    if isinstance(armature, str):
        if armature != "learnable":
            raise UnknownNameError(
                f"unknown armature option {armature!r}; valid: None, numbers, 'learnable', "
                "or a JointArmature"
            )
        return JointArmature(nq, learnable=True)
    return JointArmature(nq, armature)


def _from_data(term):
    """Mark a learnable physical term to be started from the data (calibrate)."""
    term.from_data = True
    return term


def _zero_potential_net(nq, h, activation, q_kw):
    net = PotentialNet(nq, h, activation, **q_kw)
    for p in net.net.layers[-1].parameters():
        p.data.zero_()
    return net


def _zero_input_net(nq, nu, h, activation, q_kw):
    net = InputMatrixNet(nq, nu, h, activation, **q_kw)
    for p in net.net.layers[-1].parameters():
        p.data.zero_()
    return net


#: model kinds of :func:`build_model`, with a description of each
MODEL_KINDS = {
    "bbnn": "black-box MLP on [q, q̇, u] -> q̈ (paper baseline)",
    "smmc": "fully learned SMM-C (M, V, B, F̃ networks)",
    "smm": "fully learned SMM (M, V networks, general force F(q, q̇, u))",
    "prior": "known M, V, B from the URDF + learned dissipation network",
    "prior_friction": "known M, V, B from the URDF + learnable viscous/Coulomb friction",
    "prior_physical": "URDF M, V with learnable inertial parameters, known B, learned dissipation",
    "kinematic": (
        "SMM-C on the URDF's kinematic tree: M, V rigid-body terms whose inertial parameters "
        "are learned from a naive start (the URDF's inertias unused), known B, learned "
        "dissipation"
    ),
    "true": "the true system (Pinocchio dynamics + URDF friction), nothing learned",
}

#: kinds of :data:`MODEL_KINDS` with a learned non-conservative force, whose
#: ``dissipation_form`` applies (see :func:`dissipation_form_of`)
LEARNED_FORCE_KINDS = frozenset({"smmc", "smm", "prior", "prior_physical", "kinematic"})


def build_model(
    kind: str,
    system: System | str,
    variant: str = "paper",
    hidden=None,
    periodic: bool = False,
    dissipation_form: str = DEFAULT_DISSIPATION_FORM,
    qnet: str = DEFAULT_QNET,
) -> DynamicsModel:
    """Build a model of a named kind for a system (see :data:`MODEL_KINDS`).

    Args:
        kind: one of :data:`MODEL_KINDS`.
        system: a :class:`~hybridsmm.systems.System` or a system name.
        variant: variant if ``system`` is a name.
        hidden: override the paper's widths.
        periodic: networks see angles as ``(cos q_i, sin q_i)`` (see :func:`smmc`); no
            effect on ``true``.
        dissipation_form: form of a learned :math:`\\tilde F` or :math:`F` (see
            :func:`smmc`, :func:`smm`); no effect on ``bbnn``, ``true``, ``prior_friction``.
        qnet: the SMM-C's configuration networks, ``"gram_small"`` (default), ``"gram"``,
            ``"tree"``,
            ``"fourier"``, ``"sin"`` or ``"paper"`` (see :func:`smmc`, which is given the
            system's base joints and joint tree); no effect on other kinds.

    Raises:
        UnknownNameError: unknown kind or ``qnet``, listing the valid ones.
    """
    if kind not in MODEL_KINDS:
        raise UnknownNameError(f"unknown model kind {kind!r}; valid: {sorted(MODEL_KINDS)}")
    check_qnet(qnet)
    if not isinstance(system, System):
        system = load_system(system, variant=variant)
    model = _build_model(kind, system, hidden, periodic, dissipation_form, qnet)
    if kind == "true":  # the system's own (shared) model: no record of a learned one
        return model
    smm_w, bb_w = paper_widths(system.name)
    options = {
        "hidden": _ints(hidden or (bb_w if kind == "bbnn" else smm_w)),  # as built
        "periodic": bool(periodic),
        "dissipation_form": dissipation_form,
        "qnet": qnet,
    }
    return _stamp(model, "build_model", {"kind": kind, **options}, system)


def _build_model(kind, system, hidden, periodic, dissipation_form, qnet) -> DynamicsModel:
    smm_w, bb_w = paper_widths(system.name)
    nq, nu, mask = system.nq, system.nu, system.angle_mask
    if kind == "bbnn":
        return bbnn(nq, nu, hidden or bb_w, angle_mask=mask, periodic=periodic)
    check_dissipation_form(dissipation_form)
    form = {"angle_mask": mask, "periodic": periodic, "dissipation_form": dissipation_form}
    if kind == "smmc":
        return smmc(
            nq,
            nu,
            hidden or smm_w,
            **form,
            base_mask=system.base_joint_mask,
            qnet=qnet,
            parents=system.joint_parents,
        )
    if kind == "smm":
        return smm(nq, nu, hidden or smm_w, **form)
    kw = {"hidden": hidden, "periodic": periodic, "dissipation_form": dissipation_form}
    if kind == "prior":
        return from_urdf(system, dissipation="learned", **kw)
    if kind == "prior_friction":
        return from_urdf(system, dissipation="friction", **kw)
    if kind == "prior_physical":
        return from_urdf(system, mass="physical", potential="physical", dissipation="learned", **kw)
    if kind == "kinematic":
        return from_urdf(
            system,
            mass="physical",
            potential="physical",
            dissipation="learned",
            inertia_start="kinematic",
            **kw,
        )
    return system.true_model


# ------------------------------------------------------------------ construction records
#: the builders a construction record may name, and what each needs besides its options
RECORD_BUILDERS = ("build_model", "from_urdf", "smmc", "smm", "bbnn")


def _network_record(nq, nu, hidden, activation, angle_mask, periodic) -> dict:
    """The construction-record entries every learned-network builder shares."""
    return {
        "nq": int(nq),
        "nu": int(nu),
        "hidden": _ints(hidden),
        "activation": activation,
        "angle_mask": _bools(angle_mask),
        "periodic": bool(periodic),
    }


def _ints(values) -> list[int] | None:
    return None if values is None else [int(v) for v in values]


def _bools(values) -> list[bool] | None:
    return None if values is None else [bool(v) for v in values]


def system_identity(system: System) -> dict:
    """What a model trained on ``system`` must be used with, in plain types: ``{"system":
    name, "variant": ..., "nq": ..., "nu": ..., "angle_mask": [...]}``."""
    return {
        "system": system.name,
        "variant": system.variant,
        "nq": int(system.nq),
        "nu": int(system.nu),
        "angle_mask": [bool(a) for a in system.angle_mask],
    }


def _stamp(model, builder: str, options: dict, system: System | None = None):
    """Attach the construction record (see :func:`construction_record`) to ``model``."""
    record: dict = {"builder": builder, "options": options}
    if system is not None:
        record["system"] = {"source": dict(system.source) or None, **system_identity(system)}
    model.construction = record
    return model


def construction_record(model) -> dict | None:
    """How ``model`` was built, in plain types (a copy), or ``None`` if it was not built
    by a builder of this module (or :func:`from_urdf` was given a module for a term).

    The record is ``{"builder": name, "options": {...}, "system": {...}}``: the builder
    (:func:`build_model`, :func:`from_urdf`, :func:`smmc`, :func:`smm`, :func:`bbnn`), every
    option it was called with (widths, ``qnet``, ``periodic``, dissipation form, term
    choices, armature, ...), and for the system-based builders the system's
    ``System.source`` and identity (:func:`system_identity`).
    :func:`build_from_record` builds the same architecture again; the learned values and
    the calibration live in the ``state_dict``.
    """
    record = getattr(model, "construction", None)
    return copy.deepcopy(record) if isinstance(record, dict) else None


def build_from_record(record: Mapping, system: System | None = None) -> DynamicsModel:
    """Build the model a :func:`construction_record` describes (fresh parameters).

    Args:
        record: the record.
        system: the system to build it for; default: loaded from the record's
            ``System.source``. It must be the recorded system
            (name, variant, state layout).

    Raises:
        InvalidValueError: a record that is not a construction record, or a ``system``
            other than the recorded one (named with both values).
        URDFError: the recorded URDF is missing or changed (pass ``system``).
    """
    if not isinstance(record, Mapping) or record.get("builder") not in RECORD_BUILDERS:
        got = record.get("builder") if isinstance(record, Mapping) else type(record).__name__
        raise InvalidValueError(
            f"not a construction record (builder {got!r}; valid: {list(RECORD_BUILDERS)})"
        )
    builder, options = record["builder"], record.get("options", {})
    if not isinstance(options, Mapping):
        raise InvalidValueError(f"a construction record's options must be a dict, got {options!r}")
    options = dict(options)
    funcs = {"smmc": smmc, "smm": smm, "bbnn": bbnn, "from_urdf": from_urdf}
    func = funcs.get(builder, build_model)
    known = set(inspect.signature(func).parameters) - {"system"}
    unknown = sorted(set(options) - known)
    if unknown:
        raise InvalidValueError(
            f"the construction record of {builder}() has options {unknown} that it does not "
            f"take (valid: {sorted(known)}); the record is corrupt or of a newer hybridsmm"
        )
    for key in ("hidden", "angle_mask", "base_mask", "parents"):
        if options.get(key) is not None:
            options[key] = tuple(options[key])
    if builder in ("smmc", "smm", "bbnn"):
        return func(**options)
    saved = record.get("system") or {}
    if system is None:
        if not saved.get("source"):
            raise InvalidValueError(
                f"the record names the system {saved.get('system')!r} but not how to load it "
                "(it was built by hand); pass system="
            )
        system = from_source(saved["source"])
    else:
        want = {k: saved[k] for k in ("system", "variant", "nq", "nu", "angle_mask") if k in saved}
        have = system_identity(system)
        for key, value in want.items():
            if have[key] != value:
                raise InvalidValueError(
                    f"system: the record is for {key} {value!r}, the system given has "
                    f"{have[key]!r}; pass the system the model was built for, or none"
                )
    if builder == "build_model":
        return build_model(options.pop("kind"), system, **options)
    return from_urdf(system, **options)

"""Figures and tables from a results folder: the paper's Fig. 2 and Table 1, plus a Markdown
summary with our numbers beside the paper's.

``hybridsmm report RESULTS_DIR`` reads ``RESULTS_DIR/generalization/*.json`` and
``RESULTS_DIR/swingup/*.json`` (written by :mod:`hybridsmm.experiments.sweep` or by the
single-run commands) and writes ``fig2.png``, ``table1.md``, ``summary.md`` and
``summary.json`` into ``RESULTS_DIR`` (or ``--out``), and ``fig2_configurations.png`` when
the folder holds models other than the defaults.

The figure and the first tables show the default models (:func:`is_default_label`); the
other configurations (other SMM-C networks, dissipation forms) are drawn in
``fig2_configurations.png`` and tabulated in the summary's last section. Every table names
a model the same way (:func:`display_name`): ``SMM-C`` is the default SMM-C, and any other
carries its option, ``SMM-C (qnet="paper")``.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
from collections import defaultdict
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..builders import DEFAULT_QNET, LEARNED_FORCE_KINDS
from ..components import DEFAULT_DISSIPATION_FORM
from ..exceptions import DataError
from ..io import atomic_write
from ..plotting import save as save_png
from .artifacts import (
    LEGACY_DISSIPATION_FORM,
    LEGACY_QNET,
    ResultStore,
    record_params,
    record_value,
)

__all__ = [
    "load_records",
    "generalization_table",
    "swingup_table",
    "plot_fig2",
    "SeedStats",
    "seed_ratio",
    "PAPER_MIN_RATIO",
    "table1_markdown",
    "model_label",
    "display_name",
    "is_default_label",
    "MODEL_NAMES",
    "record_form",
    "record_qnet",
    "write_report",
    "PAPER_TABLE1",
]

_log = logging.getLogger(__name__)

#: the paper's Table 1, J^π mean ± std over 5 models trained on 8192 samples
PAPER_TABLE1: dict[str, dict[str, tuple[float, float] | float]] = {
    "furuta": {"smmc": (5.24e-3, 3.14e-3), "bbnn": (6.29e0, 8.98e0), "true": 7.86e-3},
    "cartpole": {
        "smmc": (1.35e-3, 0.99e-3),
        "bbnn": (1.89e1, 1.14e1),
        "bbnn-32768": (1.80e1, 1.17e1),
        "true": 6.40e-4,
    },
    "acrobot": {"smmc": (1.55e-1, 2.94e-1), "bbnn": (0.84e1, 1.03e1), "true": 1.48e-4},
}


def load_records(results_dir: str | os.PathLike, kind: str) -> list[dict[str, Any]]:
    """All readable cell records of one kind (:meth:`ResultStore.records
    <hybridsmm.experiments.artifacts.ResultStore.records>`)."""
    return ResultStore(results_dir).records(kind)


def record_form(record: dict) -> str | None:
    """The dissipation form of a record's model: the cell's parameter, else the result's
    record of it, else ``"free"`` for a kind with a learned force in a result written
    before the form existed (``None``: no learned force, or a record without a config)."""
    p = record_params(record)
    if "dissipation_form" in p:
        return p["dissipation_form"]
    config = record.get("result", record).get("config")
    if not isinstance(config, dict):  # no record of the model at all: nothing to say
        return None
    if "dissipation_form" in config:
        return config["dissipation_form"]
    return LEGACY_DISSIPATION_FORM if p.get("model") in LEARNED_FORCE_KINDS else None


def record_qnet(record: dict) -> str | None:
    """An SMM-C record's configuration networks (:func:`hybridsmm.builders.smmc`): the
    cell's parameter, else the result's record of it, else ``"paper"`` (an SMM-C result
    written before the option existed); ``None`` for other kinds."""
    p = record_params(record)
    if p.get("model") != "smmc":
        return None
    if "qnet" in p:
        return p["qnet"]
    config = record.get("result", record).get("config")
    if isinstance(config, dict) and config.get("qnet") is not None:
        return config["qnet"]
    return LEGACY_QNET


def model_label(params: dict, form: str | None = None, qnet: str | None = None) -> str:
    """Model label of a record: the kind, ``+periodic`` for periodic angle inputs,
    ``[<form>]`` for a dissipation form other than the default (see :func:`record_form`),
    ``[qnet=<qnet>]`` for SMM-C configuration networks other than the default (see
    :func:`record_qnet`)."""
    model = params.get("model", "?")
    label = f"{model}+periodic" if params.get("periodic") else model
    if form not in (None, DEFAULT_DISSIPATION_FORM):
        label = f"{label}[{form}]"
    if qnet not in (None, DEFAULT_QNET):
        label = f"{label}[qnet={qnet}]"
    return label


#: the name of each model kind in the report's tables and figures (:func:`display_name`)
MODEL_NAMES = {
    "bbnn": "BBNN",
    "smmc": "SMM-C",
    "smm": "SMM",
    "prior": "prior",
    "kinematic": "SMM-C (kinematic tree)",
    "true": "true model",
}

_LABEL = re.compile(
    r"(?P<kind>[a-z_]+)(?P<periodic>\+periodic)?(?P<opts>(?:\[[^\]]+\])*)(?P<n>-\d+)?"
)


def display_name(label: str) -> str:
    """The name of a :func:`model_label` in the report's tables and figures.

    The kind's name (:data:`MODEL_NAMES`), then every option that differs from the default
    as the keyword that builds it: ``"smmc"`` is ``SMM-C``, ``"smmc+periodic[qnet=gram]"``
    is ``SMM-C (periodic=True, qnet="gram")``, ``"smmc[passive]"`` is
    ``SMM-C (dissipation_form="passive")``, the swing-up's ``"bbnn-32768"`` (a BBNN trained
    on more data than the others) is ``BBNN-32768``. A label of another shape is returned
    as it is.
    """
    m = _LABEL.fullmatch(label)
    if m is None:
        return label
    name = MODEL_NAMES.get(m["kind"], m["kind"]) + (m["n"] or "")
    opts = ["periodic=True"] if m["periodic"] else []
    for opt in re.findall(r"\[([^\]]+)\]", m["opts"]):
        key, _, value = opt.rpartition("=")
        opts.append(f'{key or "dissipation_form"}="{value}"')
    return f"{name} ({', '.join(opts)})" if opts else name


def is_default_label(label: str) -> bool:
    """Whether a :func:`model_label` is a model with the library's default configuration
    (any kind, raw or periodic angle inputs, any training-set size): no dissipation form or
    SMM-C networks other than the defaults."""
    return "[" not in label


class SeedStats(NamedTuple):
    """Statistics of one metric over seeds (indexable as ``(mean, std, n)`` as before)."""

    mean: float
    std: float
    n: int
    median: float
    lo: float
    hi: float
    by_seed: dict


def _stats(values: list[float], seeds: list | None = None) -> SeedStats:
    a = np.asarray(values, dtype=float)
    keys = seeds if seeds is not None else list(range(a.size))
    return SeedStats(
        float(a.mean()),
        float(a.std()),
        int(a.size),
        float(np.median(a)),
        float(a.min()),
        float(a.max()),
        dict(zip(keys, a.tolist(), strict=True)),
    )


#: the paper's claim that the report checks, BBNN / SMM-C test MSE at least this at every N
PAPER_MIN_RATIO = 10.0


def seed_ratio(table: dict, system: str, num: str, den: str, n: int) -> SeedStats | None:
    """Per-seed ratio ``num / den`` of a metric at one size (seeds present in both), e.g.
    BBNN over SMM-C test MSE; ``None`` if no seed has both."""
    a = table.get(system, {}).get(num, {}).get(n)
    b = table.get(system, {}).get(den, {}).get(n)
    if a is None or b is None:
        return None
    common = sorted(set(a.by_seed) & set(b.by_seed), key=str)
    if not common:
        return None
    return _stats([a.by_seed[k] / b.by_seed[k] for k in common], common)


def _panel(params: dict) -> str:
    """Panel of a record: the system, with its variant unless it is the paper's."""
    variant = params.get("variant", "paper")
    return params["system"] if variant == "paper" else f"{params['system']} ({variant})"


def generalization_table(
    records: list[dict], metric: str = "test_mse"
) -> dict[str, dict[str, dict[int, tuple]]]:
    """``{system: {model: {n_train: SeedStats}}}`` of a metric (test MSE) over seeds.

    :class:`SeedStats` holds mean, std, count, median, min, max and the value of each seed
    (``stats[0:3]`` is ``(mean, std, n)``). Records of another variant than the paper's are
    kept apart, under ``"<system> (<variant>)"``.
    """
    acc: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(dict)))
    for i, rec in enumerate(records):
        p = record_params(rec)
        value = record_value(rec, metric)
        if value is None or not {"system", "model", "n_train"} <= p.keys():
            continue
        acc[_panel(p)][model_label(p, record_form(rec), record_qnet(rec))][int(p["n_train"])][
            p.get("seed", f"#{i}")
        ] = value
    return {
        s: {
            m: {n: _stats(list(v.values()), list(v)) for n, v in sorted(by_n.items())}
            for m, by_n in models.items()
        }
        for s, models in acc.items()
    }


def swingup_table(records: list[dict]) -> dict[str, dict[str, dict[str, tuple]]]:
    """``{system: {model label: {"J": (mean, std, n), "final": (mean, std, n)}}}``.

    A BBNN trained on more data than the others is labelled ``bbnn-<n_train>``. Records of
    another variant than the paper's are kept apart, under ``"<system> (<variant>)"``.
    """
    acc: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    sizes = [
        int(record_params(r).get("n_train", 0))
        for r in records
        if record_params(r).get("model") != "true"
    ]
    common = max(set(sizes), key=sizes.count) if sizes else 0
    for rec in records:
        p = record_params(rec)
        label = model_label(p, record_form(rec), record_qnet(rec))
        n = int(p.get("n_train", 0) or 0)
        if label not in ("true",) and n and n != common:
            label = f"{label}-{n}"
        J = record_value(rec, "J")
        final = record_value(rec, "final_distance")
        panel = _panel({"system": "?", **p})
        if J is not None:
            acc[panel][label]["J"].append(J)
        if final is not None:
            acc[panel][label]["final"].append(final)
        solver = rec.get("result", rec).get("solver", {})
        if isinstance(solver, dict) and "success" in solver:
            acc[panel][label]["converged"].append(float(bool(solver["success"])))
    return {
        s: {m: {k: _stats(v) for k, v in d.items()} for m, d in models.items()}
        for s, models in acc.items()
    }


def _kind_of(label: str) -> str:
    """The model kind of a :func:`model_label`."""
    return label.split("+")[0].split("[")[0]


def _bbnn_of(label: str) -> str:
    """The BBNN label with the angle inputs of ``label``."""
    return "bbnn+periodic" if "+periodic" in label else "bbnn"


#: one colour per model kind in every panel (periodic variants dashed, other SMM-C
#: configuration networks dotted, same colour)
_MODEL_COLORS = {
    "bbnn": "C0",
    "smmc": "C1",
    "smm": "C2",
    "prior": "C3",
    "kinematic": "C4",
    "true": "C7",
}
#: marker and line of SMM-C cells with non-default configuration networks in Fig. 2 (drawn
#: faded, without their band; periodic cells keep the marker, dashed): the previous default
#: ``"gram"`` diamonds dashed, ``"fourier"`` triangles dash-dotted, ``"sin"`` triangles
#: dotted, the paper's crosses dotted (the default's are circles, periodic squares)
_OTHER_QNET_STYLES = {"gram": "d--", "fourier": "v-.", "sin": "^:", "paper": "x:"}
#: at most this many series get a legend in each panel of Fig. 2; more get one below them
_LEGEND_IN_PANEL = 4


def plot_fig2(
    table: dict, path: str | os.PathLike, ylabel: str = "test MSE (median, min–max over seeds)"
) -> Path:
    """Error against training-set size (paper Fig. 2): one panel per system, log–log, one
    line per model through the median over seeds with a band from the smallest to the
    largest seed.

    Args:
        table: :func:`generalization_table`'s ``{system: {model: {n: (mean, std, n)}}}``.
        path: PNG path.
        ylabel: label of the error axis.

    Returns:
        the PNG path.

    Raises:
        DataError: the table is empty.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    systems = sorted(table)
    if not systems:
        raise DataError("no generalization results to plot; pass result dicts or JSON paths")
    # up to two panels side by side, more in a grid of two columns (legible on a page)
    ncols = min(2, len(systems))
    nrows = -(-len(systems) // ncols)
    n_series = len({m for s in systems for m in table[s]})
    shared = n_series > _LEGEND_IN_PANEL  # many series: one legend under the panels
    legend_h = 0.25 * -(-n_series // 3) + 0.2 if shared else 0.0  # inches, 3 columns
    ratios = [3.9] * nrows + ([legend_h] if shared else [])
    fig, axes = plt.subplots(len(ratios), ncols, figsize=(5.2 * ncols, sum(ratios)),
                             squeeze=False, gridspec_kw={"height_ratios": ratios})  # fmt: skip
    legend_ax = None
    if shared:  # the last row is one axis holding the legend
        grid = axes[-1, 0].get_gridspec()
        for ax in axes[-1]:
            ax.remove()
        axes = axes[:-1]
        legend_ax = fig.add_subplot(grid[-1, :])
        legend_ax.axis("off")
    for ax in axes.flat[len(systems) :]:
        ax.remove()
    for ax, s in zip(axes.flat, systems, strict=False):
        for model, by_n in sorted(table[s].items()):
            ns = np.array(sorted(by_n))
            med = np.array([by_n[n].median for n in ns])
            lo = np.array([by_n[n].lo for n in ns])
            hi = np.array([by_n[n].hi for n in ns])
            color = _MODEL_COLORS.get(_kind_of(model), None)
            style = "s--" if "+periodic" in model else "o-"
            other = re.search(r"\[qnet=(\w+)\]", model)  # an SMM-C's other networks: faded
            alpha = 0.55 if other else 1.0
            if other:  # marker and line per qnet; periodic inputs keep the dashes
                style = _OTHER_QNET_STYLES.get(other.group(1), "x:")
                style = style[0] + "--" if "+periodic" in model else style
            (line,) = ax.plot(ns, med, style, color=color, label=display_name(model), alpha=alpha)
            ax.errorbar(ns, med, yerr=[med - lo, hi - med], fmt="none", ecolor=line.get_color(),
                        capsize=3, alpha=0.7 * alpha)  # fmt: skip
            if len(ns) > 1 and not other:
                ax.fill_between(ns, lo, hi, color=line.get_color(), alpha=0.12)
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.set_title(s.replace("_", " "))
        ax.set_xlabel("training transitions N")
        ax.set_ylabel(ylabel)
        ax.grid(True, which="both", alpha=0.3)
    labels: dict[str, Any] = {}
    for ax in axes.flat[: len(systems)]:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            labels.setdefault(label, handle)
    if legend_ax is None:  # a few series: a legend in each panel
        for ax in axes.flat[: len(systems)]:
            ax.legend(fontsize=8)
    else:  # one legend under the panels, where it hides no line
        legend_ax.legend(list(labels.values()), list(labels), loc="center", ncol=3, fontsize=8,
                         frameon=False)  # fmt: skip
    fig.tight_layout()
    return save_png(fig, path)


def _fmt(stat) -> str:
    if stat is None:
        return "–"
    if isinstance(stat, float):
        return f"{stat:.2e}"
    mean, std = stat[0], stat[1]
    return f"({mean:.2e} ± {std:.2e})" if not math.isnan(std) else f"{mean:.2e}"


def _fmt_seeds(stat: SeedStats | None) -> str:
    """Our value over seeds: mean ± std, then the median and the seed count."""
    if stat is None:
        return "–"
    return f"{_fmt(stat)}, median {stat.median:.2e} ({stat.n})"


def table1_markdown(sw: dict, models: str = "default") -> str:
    """Table 1 in Markdown, our J^π (mean ± std, median and seed count) beside the paper's,
    then final distances and how many SQP runs converged.

    Args:
        sw: :func:`swingup_table`.
        models: ``"default"``: the models of the paper's table with the library's defaults
            (:func:`is_default_label`), each column of ours beside the paper's;
            ``"all"``: every model measured, the other configurations in columns of their
            own.
    """
    if models not in ("default", "all"):
        raise DataError(f"models must be 'default' or 'all', got {models!r}")
    paper_cols = ["smmc", "bbnn", "bbnn-32768", "true"]
    measured = {m for by in sw.values() for m in by}
    others = sorted(measured - set(paper_cols))
    if models == "default":
        others = [m for m in others if is_default_label(m)]
    head = ["system"]
    for c in paper_cols:
        head += [f"{display_name(c)} (ours)", f"{display_name(c)} (paper)"]
    head += [f"{display_name(c)} (ours)" for c in others]
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for s in sorted(set(sw) | set(PAPER_TABLE1)):
        row = [s]
        for c in paper_cols:
            row += [_fmt_seeds(sw.get(s, {}).get(c, {}).get("J")),
                    _fmt(PAPER_TABLE1.get(s, {}).get(c))]  # fmt: skip
        row += [_fmt_seeds(sw.get(s, {}).get(c, {}).get("J")) for c in others]
        lines.append("| " + " | ".join(row) + " |")
    # what the authors' code scored, and whether the planner converged on the model
    cols = [c for c in paper_cols if c in measured] + others
    if not cols:
        return "\n".join(lines)
    lines += [
        "",
        "Final-state distance ‖x_T ⊖ x_g‖ (mean ± std, median, seeds) and SQP runs converged "
        "on the model:",
        "",
        "| system | " + " | ".join(display_name(c) for c in cols) + " |",
        "|---" * (1 + len(cols)) + "|",
    ]
    for s in sorted(sw):
        cells = []
        for c in cols:
            d = sw[s].get(c, {})
            conv = d.get("converged")
            ok = f", {round(conv[0] * conv[2])}/{conv[2]} converged" if conv else ""
            cells.append(_fmt_seeds(d.get("final")) + ok if d else "–")
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _fmt_ratio(r: SeedStats) -> str:
    """A ratio over seeds, ``median× [min, max]``, three significant digits, no exponent."""

    def num(x: float) -> str:
        return f"{float(f'{x:.3g}'):.0f}" if abs(x) >= 100 else f"{x:.3g}"

    return f"{num(r.median)}× [{num(r.lo)}, {num(r.hi)}]"


def _pairs(models) -> list[tuple[str, str]]:
    """Each structured model's label (SMM-C, SMM, URDF-prior hybrids; any angle input,
    form or networks) with the BBNN of its inputs."""
    return [(_bbnn_of(c), c) for c in sorted(models)
            if _kind_of(c) not in ("bbnn", "true") and _bbnn_of(c) in models]  # fmt: skip


def _claim(r: SeedStats) -> str:
    return " ✓" if r.median >= PAPER_MIN_RATIO else " ✗"


def _fig2_headline(gen: dict) -> str:
    """The default models' BBNN / SMM-C ratio per system and size, raw angles and periodic
    inputs; sizes at which some system has no ratio are left out of the headline (they are
    in the per-system tables)."""
    lines = []
    for smmc, title in (("smmc", "Raw angles (the paper's inputs)"),
                        ("smmc+periodic", "Periodic angle inputs (`periodic=True`)")):  # fmt: skip
        bbnn = _bbnn_of(smmc)
        systems = [s for s in sorted(gen) if smmc in gen[s] and bbnn in gen[s]]
        ratios = {s: {n: seed_ratio(gen, s, bbnn, smmc, n) for n in gen[s][smmc]} for s in systems}
        sizes = sorted({n for s in systems for n, r in ratios[s].items() if r is not None})
        sizes = [n for n in sizes if all(ratios[s].get(n) is not None for s in systems)]
        if not sizes:
            continue
        counts = [ratios[s][n].n for s in systems for n in sizes]
        usual = max(set(counts), key=counts.count)
        lines += [f"### {title}", "", "| system | " + " | ".join(f"N = {n}" for n in sizes) + " |",
                  "|---" * (len(sizes) + 1) + "|"]  # fmt: skip
        for s in systems:
            cells = []
            for n in sizes:
                r = ratios[s][n]
                seeds = "" if r.n == usual else f" ({r.n} seeds)"
                cells.append(_fmt_ratio(r) + seeds + _claim(r))
            lines.append(f"| {s} | " + " | ".join(cells) + " |")
        lines += ["", f"{usual} seeds per cell unless stated.", ""]
    return "\n".join(lines)


def _fig2_per_system(gen: dict) -> str:
    """Per system, the default models' test MSE and ratio at each size and angle input
    where both the BBNN and the SMM-C have run."""
    lines = []
    for s in sorted(gen):
        rows = []
        for n in sorted({n for m in gen[s] for n in gen[s][m]}):
            for smmc, inputs in (("smmc", "raw"), ("smmc+periodic", "periodic")):
                bbnn = _bbnn_of(smmc)
                r = seed_ratio(gen, s, bbnn, smmc, n)
                if r is None:
                    continue
                b, c = gen[s][bbnn][n], gen[s][smmc][n]
                rows.append(f"| {n} | {inputs} | {_fmt_mse(b)} | {_fmt_mse(c)} | "
                            f"{_fmt_ratio(r)}{_claim(r)} |")  # fmt: skip
        if rows:
            lines += [f"### {s}", "", "| N | angles | BBNN | SMM-C | BBNN / SMM-C |",
                      "|---|---|---|---|---|", *rows, ""]  # fmt: skip
    return "\n".join(lines)


def _fmt_mse(v: SeedStats | None) -> str:
    return f"{v.median:.3g} [{v.lo:.3g}, {v.hi:.3g}] ({v.n})" if v else "–"


def _fig2_markdown(gen: dict) -> str:
    """Per system: median [min, max] test MSE of every model (every configuration) at each
    size, and the per-seed BBNN / SMM-C ratio of each SMM-C (median [min, max]) checked
    against the paper's claim."""
    lines = []
    for s in sorted(gen):
        models = sorted(gen[s])
        pairs = _pairs(gen[s])
        sizes = sorted({n for m in models for n in gen[s][m]})
        head = [*map(display_name, models),
                *(f"{display_name(b)} / {display_name(c)}" for b, c in pairs)]  # fmt: skip
        lines += [
            f"### {s}",
            "",
            "| N | " + " | ".join(head) + " |",
            "|---" * (len(head) + 1) + "|",
        ]
        for n in sizes:
            row = [_fmt_mse(gen[s][m].get(n)) for m in models]
            for b, c in pairs:
                r = seed_ratio(gen, s, b, c, n)
                row.append(_fmt_ratio(r) + _claim(r) if r else "–")
            lines.append(f"| {n} | " + " | ".join(row) + " |")
        lines.append("")
    lines.append(_RATIO_NOTE)
    return "\n".join(lines)


#: how the report's ratios are computed, under every table of them
_RATIO_NOTE = (
    f"Ratios are per seed (same data for both models), median [min, max] over seeds; ✓: "
    f"the median is ≥ {PAPER_MIN_RATIO:g}, the paper's claim at every N (it reports the "
    f"SMM-C's error 10–1000× below the BBNN's)."
)


def write_report(results_dir: str | os.PathLike, out_dir: str | os.PathLike | None = None) -> dict:
    """Write ``fig2.png``, ``table1.md``, ``summary.md``, ``summary.json`` (and
    ``fig2_configurations.png`` if the results hold other configurations than the
    defaults); return the paths.

    ``fig2.png`` and ``table1.md`` show the default models (:func:`is_default_label`);
    ``summary.md`` has the headline ratios, the default models' test MSE per system,
    Table 1 (where the folder holds swing-ups; so does ``table1.md``), and, if the results hold other configurations, a last section (*Other
    configurations*) with every model measured;
    ``summary.json`` holds every table, keyed by :func:`model_label`.
    """
    results_dir = Path(results_dir)
    if not results_dir.is_dir():
        raise DataError(f"results folder {results_dir} does not exist; run a study first")
    out = Path(out_dir) if out_dir else results_dir
    out.mkdir(parents=True, exist_ok=True)
    gen = generalization_table(load_records(results_dir, "generalization"))
    sw = swingup_table(load_records(results_dir, "swingup"))
    default = {s: {m: v for m, v in by.items() if is_default_label(m)} for s, by in gen.items()}
    default = {s: by for s, by in default.items() if by}
    paths: dict[str, str] = {}
    if default:
        paths["fig2"] = str(plot_fig2(default, out / "fig2.png"))
    if any(not is_default_label(m) for by in gen.values() for m in by):
        paths["fig2_configurations"] = str(plot_fig2(gen, out / "fig2_configurations.png"))
    table1 = table1_markdown(sw) if sw else ""
    if sw:  # a folder without swing-ups (a generalization-only study) gets no empty Table 1
        _write_text(out / "table1.md", table1 + "\n")
        paths["table1"] = str(out / "table1.md")
    headline = _fig2_headline(default) if default else ""
    summary = ["# hybridsmm reproduction summary", ""]
    if headline:
        summary += [
            "## Generalization (paper Fig. 2): BBNN / SMM-C test MSE",
            "",
            headline,
            _RATIO_NOTE,
            "",
            "## Generalization per system: test MSE, median [min, max] over seeds (count)",
            "",
            _fig2_per_system(default),
        ]
    elif gen:
        summary += ["No cell pairs the default BBNN with the default SMM-C; every model measured "
                    "is under *Other configurations*.", ""]  # fmt: skip
    else:
        summary += ["_no generalization results_", ""]
    if sw:
        summary += [
            "## Swing-up (paper Table 1): J^π = min_t ‖x_t ⊖ x_g‖², mean ± std",
            "",
            table1,
            "",
        ]
    others = any(not is_default_label(m) for by in [*gen.values(), *sw.values()] for m in by)
    if others:
        summary += [
            "## Other configurations",
            "",
            "Every model in the results folder, the defaults included.",
            "",
            "### Generalization: test MSE, median [min, max] over seeds (count)",
            "",
            _fig2_markdown(gen).replace("\n### ", "\n#### ").replace("### ", "#### ", 1)
            if gen
            else "_no generalization results_",
            "",
        ]
        if sw:
            summary += ["### Swing-up: J^π, mean ± std", "", table1_markdown(sw, models="all"), ""]
    _write_text(out / "summary.md", "\n".join(summary))
    paths["summary"] = str(out / "summary.md")
    _write_text(
        out / "summary.json",
        json.dumps({"generalization": _jsonable(gen), "swingup": _jsonable(sw)}, indent=2),
    )
    paths["summary_json"] = str(out / "summary.json")
    return paths


def _write_text(path: Path, text: str) -> None:
    with atomic_write(path, "w") as fh:
        fh.write(text)


def _jsonable(table: dict) -> dict:
    def conv(v):
        if isinstance(v, dict):
            return {str(k): conv(x) for k, x in v.items()}
        if isinstance(v, SeedStats):
            return {
                "mean": v.mean, "std": v.std, "n": v.n, "median": v.median, "min": v.lo,
                "max": v.hi, "by_seed": {str(k): x for k, x in v.by_seed.items()},
            }  # fmt: skip
        if isinstance(v, tuple):
            return {"mean": v[0], "std": v[1], "n": v[2]}
        return v

    return conv(table)

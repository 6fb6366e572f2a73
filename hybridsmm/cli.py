"""The ``hybridsmm`` command line: re-run the paper's experiments.

This module is the whole command line: :func:`build_parser` declares every subcommand and
its options, and each subcommand's handler calls the library (:mod:`hybridsmm.experiments`)
and prints what it wrote. Results are written as JSON and plots as PNG.

A library error (:class:`~hybridsmm.exceptions.HybridSMMError`) ends the command with a
one-line message on stderr and exit status 1; ``--debug`` (or ``HYBRIDSMM_DEBUG=1``) shows
the full traceback instead.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from .exceptions import HybridSMMError

__all__ = ["main", "build_parser"]

#: environment variable that turns on ``--debug``
DEBUG_ENV = "HYBRIDSMM_DEBUG"


# ------------------------------------------------------------------ argument types
def _int_at_least(low: int) -> Callable[[str], int]:
    """An argparse type: an integer >= ``low`` (a usage error names the value otherwise)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"{value} must be >= {low}")
        return value

    parse.__name__ = f"integer >= {low}"
    return parse


_positive = _int_at_least(1)
_non_negative = _int_at_least(0)


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0 < value < math.inf:
        raise argparse.ArgumentTypeError(f"{value} must be a positive finite number")
    return value


# ------------------------------------------------------------------ handlers
def _systems(args: argparse.Namespace) -> int:
    from . import systems

    out = []
    for name in systems.SYSTEMS:
        s = systems.load(name)
        out.append(
            {
                "name": name,
                "nq": s.nq,
                "nu": s.nu,
                "joints": list(s.robot.joint_names),
                "actuated": list(s.actuated_joints),
                "angles": list(s.angle_mask),
                "x_start": s.x_start.tolist(),
                "x_goal": s.x_goal.tolist(),
            }
        )
    print(json.dumps(out, indent=2))
    return 0


def _generalization(args: argparse.Namespace) -> int:
    import torch

    from .experiments.artifacts import save_result
    from .experiments.generalization import plot_generalization, run_generalization

    if args.plot:
        print(f"wrote {plot_generalization(args.plot, args.png)}")
        return 0
    torch.set_num_threads(max(1, args.threads))
    res = run_generalization(
        args.system,
        args.model,
        args.n_train,
        args.seed,
        args.epochs,
        variant=args.variant,
        n_test=args.n_test,
        patience=args.patience or None,
        batch_size=args.batch_size,
        progress=False if args.no_progress else None,
        model_out=args.save_model,
        periodic=args.periodic,
    )
    m = res["metrics"]
    print(
        f"{args.system} {args.model} N={args.n_train} seed={args.seed}: test MSE "
        f"{m['test_mse']:.3e} (best epoch {res['training']['best_epoch']}, "
        f"{res['timings']['train_s']:.1f} s training)"
    )
    if args.json is not None:
        print(f"wrote {save_result(res, args.json)}")
    return 0 if math.isfinite(m["test_mse"]) else 1


def _swingup(args: argparse.Namespace) -> int:
    from .experiments.artifacts import save_result
    from .experiments.swingup import plot_swingup, run_swingup

    res = run_swingup(
        args.system,
        args.model,
        args.checkpoint,
        method=args.method,
        grid=args.grid,
        switch_radius=args.switch_radius,
        workers=args.workers,
        progress=not args.no_progress,
    )
    out = {k: res[k] for k in ("J", "final_distance", "best_weights", "solver", "timings")}
    print(json.dumps(out, indent=2))
    if args.json:
        print(f"wrote {save_result(res, args.json)}")
    if args.plot:
        print(f"wrote {plot_swingup(res, args.plot)}")
    return 0 if res["solver"]["success"] else 1


def _table1_edit(args: argparse.Namespace):
    """The ``hybridsmm table1`` options as an edit of the preset's tables: ``--systems``
    filters, ``--seeds`` sets ``range(seeds)``, ``--epochs``/``--n-test``/``--grid`` replace
    their values in every table, ``--n-train`` the size of the main row (the first table of
    each kind) and ``--quick`` drops the extra rows (the later tables)."""

    def edit(data: dict) -> dict:
        for kind, size_key in (("generalization", "sizes"), ("swingup", "n_train")):
            if kind not in data:
                continue
            tables = data[kind] if isinstance(data[kind], list) else [data[kind]]
            kept = []
            for i, table in enumerate(tables[:1] if args.quick else tables):
                t = dict(table)
                if args.systems is not None:
                    t["systems"] = [s for s in t.get("systems", []) if s in args.systems]
                    if not t["systems"]:
                        continue
                if args.seeds is not None:
                    t["seeds"] = list(range(args.seeds))
                if i == 0 and args.n_train is not None:
                    t[size_key] = [args.n_train] if size_key == "sizes" else args.n_train
                for key, value in (("epochs", args.epochs), ("n_test", args.n_test)):
                    if value is not None:
                        t[key] = value
                if kind == "swingup" and args.grid is not None:
                    t["grid"] = args.grid
                kept.append(t)
            data[kind] = kept
        return data

    return edit


def _table1(args: argparse.Namespace) -> int:
    from .experiments.report import load_records, swingup_table, table1_markdown
    from .experiments.sweep import load_study, run_study

    study = load_study(args.preset, edit=_table1_edit(args))
    run_study(study, args.results, workers=args.workers, progress=not args.no_progress)
    print(table1_markdown(swingup_table(load_records(args.results, "swingup"))))
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from .experiments.report import write_report
    from .experiments.sweep import load_study, run_study

    study = load_study(args.study)
    counts = run_study(
        study,
        args.results,
        executor=args.executor,
        workers=args.workers,
        address=args.address,
        progress=not args.no_progress,
        batch=not args.no_batch,
    )
    print(json.dumps({"study": study.name, "results": str(args.results), **counts}))
    if args.report:
        for k, v in write_report(args.results).items():
            print(f"{k}: {v}")
    return 0


def _report(args: argparse.Namespace) -> int:
    from .experiments.report import write_report

    for k, v in write_report(args.results_dir, args.out).items():
        print(f"{k}: {v}")
    return 0


# ------------------------------------------------------------------ the parser
def _first_paragraph(doc: str | None) -> str:
    return (doc or "").strip().split("\n\n")[0].replace("\n", " ")


def _add_generalization(sub) -> None:
    from .builders import MODEL_KINDS
    from .experiments import generalization

    p = sub.add_parser(
        "generalization",
        help="train a model on N transitions and report the test error (paper Fig. 2)",
        description=_first_paragraph(generalization.__doc__),
    )
    p.add_argument("--system", default="cartpole", help="bundled system (default cartpole)")
    p.add_argument("--variant", default="paper", choices=("paper", "friction"))
    p.add_argument("--model", default="smmc", choices=sorted(MODEL_KINDS), help="model kind")
    p.add_argument("--n-train", type=_positive, default=1024, help="training transitions")
    p.add_argument("--seed", type=_non_negative, default=0)
    p.add_argument("--epochs", type=_positive, default=2000)
    p.add_argument("--patience", type=_non_negative, default=500, help="early stopping (0: off)")
    p.add_argument(
        "--n-test", type=_positive, default=None, help="test transitions (default paper)"
    )
    p.add_argument("--batch-size", type=_positive, default=256)
    p.add_argument("--threads", type=_positive, default=1, help="torch threads (default 1)")
    p.add_argument("--json", type=Path, default=None, help="write the result here")
    p.add_argument("--save-model", type=Path, default=None, help="save the trained weights here")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument(
        "--periodic",
        action="store_true",
        help="networks see angles as (cos q, sin q) (the paper: raw angles)",
    )
    p.add_argument(
        "--plot",
        nargs="+",
        type=Path,
        default=None,
        metavar="JSON",
        help="instead of training: plot these result JSONs (error vs N) to --png",
    )
    p.add_argument("--png", type=Path, default=Path("generalization.png"))
    p.set_defaults(func=_generalization)


def _add_swingup(sub) -> None:
    from .experiments.swingup import GRIDS, SWINGUP_SYSTEMS

    p = sub.add_parser("swingup", help="plan a swing-up on a model, track it on the true system")
    p.add_argument("--system", choices=SWINGUP_SYSTEMS, default="cartpole")
    p.add_argument("--model", default="true", help="model kind (true, smmc, bbnn, ...)")
    p.add_argument("--checkpoint", default=None, help="weights of the trained model")
    p.add_argument("--method", choices=("rk4_shooting", "hermite_simpson"), default="rk4_shooting")
    p.add_argument("--grid", choices=sorted(GRIDS), default="paper")
    p.add_argument("--switch-radius", type=_positive_float, default=None)
    p.add_argument("--workers", type=_positive, default=None)
    p.add_argument("--json", default=None, help="write the full result here")
    p.add_argument("--plot", default=None, help="PNG of nominal vs realised trajectories")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_swingup)

    t = sub.add_parser(
        "table1",
        help="train models and assemble the paper's Table 1 (a sweep preset, default table1)",
    )
    t.add_argument("--preset", default="table1", help="study preset or TOML file (default: table1)")
    t.add_argument("--results", default="results/table1")
    t.add_argument(
        "--systems", nargs="+", choices=SWINGUP_SYSTEMS, default=None, help="keep only these"
    )
    t.add_argument("--seeds", type=_positive, default=None, help="seeds 0..SEEDS-1 (preset: 5)")
    t.add_argument("--n-train", type=_positive, default=None, help="main row's N (preset: 8192)")
    t.add_argument("--epochs", type=_positive, default=None, help="preset: 2000")
    t.add_argument("--n-test", type=_positive, default=None, help="preset: 4096")
    t.add_argument("--grid", choices=sorted(GRIDS), default=None, help="preset: paper")
    t.add_argument("--workers", type=_positive, default=None)
    t.add_argument("--quick", action="store_true", help="only the main row (no BBNN-32768)")
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(func=_table1)


def _add_sweep(sub) -> None:
    from .experiments.sweep import EXECUTORS, PRESETS

    p = sub.add_parser(
        "sweep", help="run a study (TOML file or preset) cell by cell, resuming where it stopped"
    )
    p.add_argument("study", help=f"TOML file or preset name {list(PRESETS)}")
    p.add_argument("--results", default="results", help="output folder (default: results)")
    p.add_argument("--executor", choices=EXECUTORS, default="local")
    p.add_argument("--workers", type=_positive, default=None, help="parallel jobs (default: cores)")
    p.add_argument("--address", default=None, help="Ray cluster address (executor ray)")
    p.add_argument("--report", action="store_true", help="write Fig. 2, Table 1 and summary")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--no-batch",
        action="store_true",
        help="train every generalization cell alone (default: the seeds of a structured "
        "model train together, same results up to round-off)",
    )
    p.set_defaults(func=_sweep)


def _add_report(sub) -> None:
    p = sub.add_parser("report", help="draw Fig. 2, Table 1 and a summary from results")
    p.add_argument("results_dir", help="folder written by `hybridsmm sweep`")
    p.add_argument("--out", default=None, help="output folder (default: the results folder)")
    p.set_defaults(func=_report)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand (``systems``, ``generalization``,
    ``swingup``, ``table1``, ``sweep``, ``report``); each sets ``func``, its handler."""
    parser = argparse.ArgumentParser(prog="hybridsmm", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging")
    parser.add_argument(
        "--debug",
        action="store_true",
        help=f"show the full traceback of an error (also {DEBUG_ENV}=1)",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("systems", help="list the bundled systems")
    p.set_defaults(func=_systems)
    _add_generalization(sub)
    _add_swingup(sub)
    _add_sweep(sub)
    _add_report(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``hybridsmm`` console script; returns the exit status.

    A :class:`~hybridsmm.exceptions.HybridSMMError` prints ``hybridsmm: error: <message>``
    on stderr and returns 1, unless ``--debug`` or ``HYBRIDSMM_DEBUG=1`` asks for the
    traceback (the error is then re-raised).
    """
    args = build_parser().parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    debug = args.debug or os.environ.get(DEBUG_ENV, "") not in ("", "0")
    try:
        return int(args.func(args) or 0)
    except HybridSMMError as err:
        if debug:
            raise
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        print(f"hybridsmm: error: {first} ({type(err).__name__}; --debug shows the traceback)",
              file=sys.stderr)  # fmt: skip
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

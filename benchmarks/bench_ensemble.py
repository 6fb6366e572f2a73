"""Throughput of batched training: models·epochs per second, batched against one at a time.

``E`` independent models of one kind (the paper's widths, each from its own seed and on
its own N = 1024 transitions, 10 % held out for validation; batch 256, RK4 at dt = 0.05,
float64, AdamW) are trained for a few epochs twice in the same process: once with
:class:`~hybridsmm.training.BatchedTrainer` (one vectorised computation) and once
model by model with :class:`~hybridsmm.training.Trainer`. Both sides do the same work
(optimiser steps and validation passes); the ratio is batched / one-at-a-time throughput.

    python benchmarks/bench_ensemble.py                          # cartpole, 5 and 20 models
    python benchmarks/bench_ensemble.py --models 5 --kinds smmc --epochs 3 --json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import torch

import hybridsmm as hs
from hybridsmm import data
from hybridsmm.training import BatchedTrainer, Trainer, TrainingConfig


def _setup(kind: str, system, n_models: int, n: int, epochs: int):
    splits = [
        data.train_val_split(data.sample_transitions(system, n, seed=e), 0.1, seed=e)
        for e in range(n_models)
    ]
    configs = [
        TrainingConfig(epochs=epochs, patience=None, seed=e, progress=False)
        for e in range(n_models)
    ]

    def models():
        torch.manual_seed(0)
        return [hs.build_model(kind, system) for _ in range(n_models)]

    return splits, configs, models


def _timed(fn) -> tuple[float, float]:
    w, c = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w, time.process_time() - c


def measure(kind: str, system, n_models: int, n: int, epochs: int, repeats: int) -> dict:
    """Best-of-``repeats`` wall and CPU (process) time of each side, in models·epochs per
    second. On a shared, loaded machine the CPU time is the steadier of the two (it does
    not count the time other processes hold the core); the best run is the least disturbed.
    """
    splits, configs, build = _setup(kind, system, n_models, n, epochs)
    warm = [dataclasses.replace(c, epochs=1) for c in configs[:2]]
    trains, vals = [s[0] for s in splits], [s[1] for s in splits]

    def batched():
        BatchedTrainer(build(), configs).fit(trains, vals)

    def one_at_a_time():
        for m, c, tr, va in zip(build(), configs, trains, vals, strict=True):
            Trainer(m, c).fit(tr, va)

    # warm-up, untimed: the first vmap of a process imports and initialises torch.func
    # (seconds, once), which is not a cost of the group being timed
    BatchedTrainer(build()[:2], warm).fit(trains[:2], vals[:2])
    times = {"batched": [], "one_at_a_time": []}
    for _ in range(repeats):
        times["batched"].append(_timed(batched))
        times["one_at_a_time"].append(_timed(one_at_a_time))
    work = n_models * epochs
    out = {"kind": kind, "models": n_models, "epochs": epochs}
    for side, ts in times.items():
        out[f"{side}_wall_s"] = min(t[0] for t in ts)
        out[f"{side}_cpu_s"] = min(t[1] for t in ts)
        out[f"{side}_model_epochs_per_s"] = work / out[f"{side}_wall_s"]
        out[f"{side}_model_epochs_per_cpu_s"] = work / out[f"{side}_cpu_s"]
    out["ratio_wall"] = out["one_at_a_time_wall_s"] / out["batched_wall_s"]
    out["ratio_cpu"] = out["one_at_a_time_cpu_s"] / out["batched_cpu_s"]
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--system", default="cartpole")
    p.add_argument("--n", type=int, default=1024, help="transitions per model (10%% validation)")
    p.add_argument("--models", type=int, nargs="+", default=[5, 20], help="group sizes E")
    p.add_argument("--kinds", nargs="+", default=["smmc", "bbnn"])
    p.add_argument("--epochs", type=int, default=3, help="epochs per run")
    p.add_argument("--repeats", type=int, default=2, help="runs per side (best is kept)")
    p.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    p.add_argument("--json", action="store_true", help="print one JSON object instead")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    system = hs.systems.load(args.system)
    rows = []
    for kind in args.kinds:
        for e in args.models:
            r = measure(kind, system, e, args.n, args.epochs, args.repeats)
            rows.append(r)
            if not args.json:
                print(
                    f"{args.system} {kind:5s} E={e:3d}: model·epochs/s batched "
                    f"{r['batched_model_epochs_per_s']:6.2f} (per CPU s "
                    f"{r['batched_model_epochs_per_cpu_s']:6.2f}), one at a time "
                    f"{r['one_at_a_time_model_epochs_per_s']:6.2f} "
                    f"({r['one_at_a_time_model_epochs_per_cpu_s']:6.2f}); ratio "
                    f"{r['ratio_wall']:.2f}x wall, {r['ratio_cpu']:.2f}x CPU"
                )
    if args.json:
        info = {"system": args.system, "n": args.n, "threads": args.threads}
        print(json.dumps({"config": info, "results": rows}, indent=2))


if __name__ == "__main__":
    start = time.perf_counter()
    main()
    print(f"total {time.perf_counter() - start:.1f} s", file=sys.stderr)

"""One paper-protocol generalization run of the raw-angle SMM-C with a chosen form of F̃.

    python trial.py SYSTEM N SEED FORM >> trials.jsonl

FORM is a :class:`hybridsmm.components.DissipationNet` form (``passive``, ``rest``,
``free``) or ``zero`` (no F̃ at all, as in the authors' control-affine model). The test
set is the paper's at N >= 4096 and its first 8192 transitions below, as in the study's
small-N screening runs.
"""

from __future__ import annotations

import json
import sys

import hybridsmm.builders as builders
from hybridsmm.components import ZeroDissipation
from hybridsmm.experiments.generalization import run_generalization


def main(system: str, n: int, seed: int, form: str) -> dict:
    kw = {"dissipation_form": form}
    if form == "zero":  # the builder's F̃ network replaced by F̃ = 0
        builders.DissipationNet = lambda nq, *a, **k: ZeroDissipation(nq)
        kw = {}
    n_test = None if n >= 4096 else 8192
    r = run_generalization(system, "smmc", n, seed, 2000, n_test=n_test, progress=False,
                           keep_history=False, **kw)  # fmt: skip
    return {"system": system, "n_train": n, "seed": seed, "form": form,
            "test_mse": r["metrics"]["test_mse"], "best_epoch": r["training"]["best_epoch"],
            "n_test": r["config"]["n_test"]}  # fmt: skip


if __name__ == "__main__":
    s, n, seed, form = sys.argv[1:5]
    print(json.dumps(main(s, int(n), int(seed), form)))

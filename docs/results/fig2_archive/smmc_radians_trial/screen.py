"""The screening runs of the radian-rule trial (``screen.jsonl`` beside this file).

    python screen.py VARIANT SYSTEM N EPOCHS SEED [MODEL [N_TEST]]

One ``run_generalization`` (the paper protocol; ``N_TEST`` = 8192 for the 500-epoch runs,
the paper's test sets by default, as for the 2000-epoch runs) with the calibration rule
patched in this process only. Variants:

* ``base``: the library's rule (raw angles standardised by the data's spread);
* ``ell<k>``: raw angles fed with shift 0 and scale ``k`` rad (``ell1``: in radians);
* ``ell1w``: ``ell1`` with the first-layer angle columns divided by the data's spread, so
  the initial function is ``base``'s and only the speed at which those columns learn
  differs;
* ``noF``: ``base`` with the SMM-C's F̃ network frozen at its zero start.

It appends one JSON line per run to ``results.jsonl`` in the working directory.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time

import torch

import hybridsmm.experiments.generalization as generalization
import hybridsmm.scaling as scaling
import hybridsmm.training.trainer as trainer
from hybridsmm.components import DissipationNet
from hybridsmm.systems import load


def main() -> None:
    torch.set_num_threads(1)
    variant, system = sys.argv[1], sys.argv[2]
    n, epochs, seed = int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
    model = sys.argv[6] if len(sys.argv) > 6 else "smmc"
    n_test = int(sys.argv[7]) if len(sys.argv) > 7 else None
    mask = torch.tensor(load(system).angle_mask)
    from_dataset = scaling.DataScales.from_dataset.__func__
    calibrate, build_model = trainer.calibrate, generalization.build_model

    def scales(cls, dataset, periodic=None):
        s = from_dataset(cls, dataset, periodic)
        if variant.startswith("ell"):
            k = float(variant[3:].replace("w", "") or 1)
            s = dataclasses.replace(
                s,
                q_scale=torch.where(mask, torch.full_like(s.q_scale, k), s.q_scale),
                q_shift=torch.where(mask, 0.0, s.q_shift),
            )
        return s

    def calibrate_first_layer(net, train, **kw):
        if variant == "ell1w":  # before calibration, so that M0 and the force scales see it
            std = train.x[:, : net.nq].std(0)
            with torch.no_grad():
                for m in scaling._nets(net):
                    weight, per = m.net.layers[0].weight, m.net.periodic
                    for i in range(net.nq):
                        if bool(mask[i]) and not (per and per[i]):
                            weight[:, i] /= float(std[i])
        return calibrate(net, train, **kw)

    def build(*args, **kw):
        net = build_model(*args, **kw)
        if variant == "noF":
            for m in net.modules():
                if isinstance(m, DissipationNet):
                    for p in m.parameters():
                        p.requires_grad_(False)
        return net

    scaling.DataScales.from_dataset = classmethod(scales)
    trainer.calibrate = calibrate_first_layer
    generalization.build_model = build
    t = time.time()
    r = generalization.run_generalization(
        system,
        model,
        n,
        seed,
        epochs,
        n_test=n_test,
        progress=False,
        keep_history=False,
        compile=(model != "bbnn"),
    )
    out = dict(
        variant=variant,
        system=system,
        n=n,
        epochs=epochs,
        seed=seed,
        model=model,
        test=r["metrics"]["test_mse"],
        train=r["training"]["final_train_loss"],
        val=r["training"]["best_val_loss"],
        best=r["training"]["best_epoch"],
        s=time.time() - t,
    )
    print(json.dumps(out))
    with open("results.jsonl", "a") as f:
        f.write(json.dumps(out) + "\n")


if __name__ == "__main__":
    main()

"""Largest differences of each loss against its hand computation and against TorchRL's loss.

Not a test (the tests assert the same comparisons within tolerances); this prints the actual
numbers, for the record. Run from the repository root:

    python -m benchmarks.loss_parity [--seeds 20] [--json out.json] [--markdown out.md]
"""

from __future__ import annotations

import argparse
import warnings

import torch
from torchrl.objectives import DDPGLoss as TorchRLDDPG
from torchrl.objectives import SACLoss as TorchRLSAC
from torchrl.objectives import TD3Loss as TorchRLTD3

from benchmarks import _report
from cc_torchrl.objectives import DDPGLoss, SACLoss, TD3Loss
from tests.objectives import test_ddpg, test_sac, test_sd3, test_td3
from tests.objectives.contract import passes, perturb_targets, seeded
from tests.objectives.helpers import SPEC, critics, deterministic_actor, make_batch, stochastic_actor

REFERENCES = {
    "DDPG": test_ddpg.TestDDPGLoss,
    "TD3": test_td3.TestTD3Loss,
    "SAC": test_sac.TestSACLoss,
    "SD3": test_sd3.TestSD3Loss,
    "SD3 (importance sampling)": test_sd3.TestSD3LossImportanceSampling,
}


def max_abs(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.detach().double() - b.detach().double()).abs().max())


def against_reference(seeds: int) -> dict[str, dict[str, float]]:
    rows = {}
    for name, cls in REFERENCES.items():
        case = cls()
        worst: dict[str, float] = {}
        for seed in range(seeds):
            loss = case.make_loss()
            perturb_targets(loss)
            td = make_batch(seed=seed)
            out = seeded(passes, loss, td.clone(), seed=seed)  # every term with its metadata, as the tests
            for key, value in case.reference(loss, td.clone(), seed=seed).items():
                worst[key] = max(worst.get(key, 0.0), max_abs(out[key], value))
        rows[name] = worst
    return rows


def against_torchrl(seeds: int) -> dict[str, dict[str, float]]:
    def ddpg():
        actor, critic = deterministic_actor(), critics(1)[0]
        return DDPGLoss(actor, critic), TorchRLDDPG(actor, critic, delay_actor=True, loss_function="l2")

    def td3():
        actor, qs = deterministic_actor(), critics(2)
        kw = dict(action_spec=SPEC, loss_function="l2", policy_noise=0.2, noise_clip=0.5)
        return TD3Loss(actor, qs, **kw), TorchRLTD3(actor, qs, num_qvalue_nets=2, **kw)

    def sac():
        actor, qs = stochastic_actor(), critics(2)
        kw = dict(action_spec=SPEC, loss_function="l2", alpha_init=0.5)
        return SACLoss(actor, qs, **kw), TorchRLSAC(actor, qs, num_qvalue_nets=2, **kw)

    pairs = {
        "DDPG": (ddpg, ("loss_actor", "loss_value")),
        "TD3": (td3, ("loss_actor", "loss_qvalue")),
        "SAC": (sac, ("loss_actor", "loss_qvalue", "loss_alpha", "entropy")),
    }
    rows = {}
    for name, (build, keys) in pairs.items():
        worst: dict[str, float] = {}
        for seed in range(seeds):
            ours, theirs = build()
            td = make_batch(seed=seed)
            out, ref = seeded(ours, td.clone(), seed=seed), seeded(theirs, td.clone(), seed=seed)
            for key in keys:
                worst[key] = max(worst.get(key, 0.0), max_abs(out[key], ref[key]))
        rows[name] = worst
    return rows


def markdown(results: dict, seeds: int) -> str:
    """The results as Markdown, headed by the command that produced them."""
    command = _report.command("benchmarks.loss_parity")
    lines = [f"Command: `{command}` (float32; the largest absolute difference over {seeds} seeds).", ""]
    titles = {"reference": "Against an independent plain-tensor computation of each formula:",
              "torchrl": "Against TorchRL's own losses on the same networks (the same random draws):"}
    for title, rows in results.items():
        lines += [titles[title], "", "| loss | largest differences |", "| --- | --- |"]
        lines += [f"| {name} | " + ", ".join(f"{k} {v:.1e}" for k, v in worst.items()) + " |"
                  for name, worst in rows.items()]
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.loss_parity", description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--json", default=None)
    parser.add_argument("--markdown", default=None, help="also write the tables here")
    args = _report.parse_args(parser, argv)
    warnings.filterwarnings("ignore")
    results = {"reference": against_reference(args.seeds), "torchrl": against_torchrl(args.seeds)}
    for title, rows in results.items():
        print(f"\nmax |difference| against {title} over {args.seeds} seeds (float32)")
        for name, worst in rows.items():
            cells = "  ".join(f"{k} {v:.1e}" for k, v in worst.items())
            print(f"  {name:<27} {cells}")
    _report.write_results(args.json, results, args.markdown, lambda: markdown(results, args.seeds))


if __name__ == "__main__":
    main()

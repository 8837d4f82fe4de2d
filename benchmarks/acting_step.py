"""Acting step: the per-frame cost of each acting policy, TorchRL's modules against the lean ones.

A collector calls its policy once per frame, on one environment's observation, so the policy's
per-call overhead counts as much as its arithmetic. Each acting policy of ``cc-train`` is timed
*before* -- with the TorchRL modules it used to be built from -- and *after* -- as
``build_policy`` builds it now (``cc_torchrl.modules.acting``):

* TD3 (Gaussian noise): the actor, then ``AdditiveGaussianModule`` (which checks and projects
  the action against its spec on every call) / :class:`~cc_torchrl.modules.GaussianExploration`;
* SAC (sampling): the tanh-normal ``ProbabilisticActor`` (a ``TanhNormal`` built on every
  call) / :class:`~cc_torchrl.modules.TanhNormalSampler` over the same head;
* SD3 (its Q rule, then Gaussian noise): ``SD3Policy`` and either noise module;
* DDPG (OU noise, ``loss.exploration=ou``): the actor, then TorchRL's
  ``OrnsteinUhlenbeckProcessModule`` (``eps_init=eps_end=1``, as ``noisy_policy`` built it:
  its process object, the spec projection hook, the state read, reset and written on every
  call) / :class:`~cc_torchrl.modules.OrnsteinUhlenbeckExploration` (the same process and
  state keys as a few tensor operations).

Each row also times the network alone (the actor, or ``SD3Policy``), so that *policy - network*
is what exploration costs. The input is a single-environment HalfCheetah-v5 tensordict
(observation of 17, action of 6, batch shape ``[]``, as a one-environment collector passes it),
under ``set_exploration_type(ExplorationType.RANDOM)`` and ``torch.no_grad()``; every network
size of ``--sizes`` is timed. Rounds of the contenders alternate in one process, and the ratio
is the median of the per-round ratios (before / after), so slow drifts of the machine cancel
out. With ``--collector`` the same policies also drive a real ``torchrl.collectors.Collector``
on HalfCheetah-v5 (first size only), and frames/s are reported.

Run from the repository root, on an otherwise idle machine::

    python -m benchmarks.acting_step                      # 256-256 and 400-300, 7 rounds of 2000 calls
    python -m benchmarks.acting_step --rounds 9 --collector --markdown benchmarks/results/acting_step.md
    python -m benchmarks.acting_step --policies sac td3 --sizes 256-256 --rounds 3 --calls 500
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from types import SimpleNamespace

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.data import Bounded
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import AdditiveGaussianModule, OrnsteinUhlenbeckProcessModule

from benchmarks import _report
from cc_torchrl.algorithms import spec_named
from cc_torchrl.modules import make_deterministic_actor, make_qvalue, make_tanh_normal_actor
from cc_torchrl.objectives import DDPGLoss, SACLoss, SD3Loss, TD3Loss

# HalfCheetah-v5
ENV_NAME, OBS_DIM, ACT_DIM = "HalfCheetah-v5", 17, 6
SPEC = Bounded(-torch.ones(ACT_DIM), torch.ones(ACT_DIM), (ACT_DIM,))
POLICIES = ("td3", "sac", "sd3", "ddpg")
LABELS = {"td3": "TD3 Gaussian", "sac": "SAC sampling", "sd3": "SD3 Q rule + Gaussian", "ddpg": "DDPG OU"}
#: the loss configs the policies read (the schemas' defaults)
LOSS_CFG = {
    "td3": {"exploration": "gaussian", "exploration_noise": 0.1},
    "sd3": {"exploration": "gaussian", "exploration_noise": 0.1},
    "ddpg": {"exploration": "ou", "ou_theta": 0.15, "ou_sigma": 0.2},
    "sac": {},
}


def torchrl_gaussian(env, sigma: float) -> AdditiveGaussianModule:
    """The Gaussian noise the pipeline used before: TorchRL's module, std sigma * half range."""
    spec = env.action_spec
    noise = AdditiveGaussianModule(spec, sigma_init=sigma, sigma_end=sigma, std=1.0)
    noise.std = ((spec.space.high - spec.space.low) / 2).clone()
    return noise


def torchrl_ou(env, theta: float, sigma: float) -> OrnsteinUhlenbeckProcessModule:
    """The OU noise the pipeline used before: TorchRL's module, sigma in action units, no annealing."""
    spec = env.action_spec
    scale = float((spec.space.high - spec.space.low)[0]) / 2
    return OrnsteinUhlenbeckProcessModule(spec, theta=theta, sigma=sigma * scale, eps_init=1.0, eps_end=1.0)


def build(name: str, hidden: list[int], env) -> dict[str, torch.nn.Module]:
    """``{"network", "before", "after"}`` for one algorithm: the same networks in all three."""
    kw = {"hidden_sizes": hidden}
    spec = env.action_spec
    if name == "sac":
        actor = make_tanh_normal_actor(OBS_DIM, spec, **kw)
        loss = SACLoss(actor, make_qvalue(OBS_DIM, ACT_DIM, **kw), action_spec=spec)
        # the network alone: the head that writes loc and scale
        return {"network": loss.actor_network.module[0], "before": loss.actor_network,
                "after": spec_named("sac").acting_policy(loss, LOSS_CFG["sac"], env)}
    actor = make_deterministic_actor(OBS_DIM, spec, **kw)
    critic = make_qvalue(OBS_DIM, ACT_DIM, **kw)
    loss_class = {"td3": TD3Loss, "sd3": SD3Loss, "ddpg": DDPGLoss}[name]
    loss = loss_class(actor, critic, action_spec=spec)
    after = spec_named(name).acting_policy(loss, LOSS_CFG[name], env)
    network = after[0]
    if name == "ddpg":
        before = TensorDictSequential(network, torchrl_ou(env, LOSS_CFG[name]["ou_theta"], LOSS_CFG[name]["ou_sigma"]))
    else:
        before = TensorDictSequential(network, torchrl_gaussian(env, LOSS_CFG[name]["exploration_noise"]))
    return {"network": network, "before": before, "after": after}


def step_input(batch: tuple[int, ...]) -> TensorDict:
    """What a one-environment collector hands its policy: the observation and the init flag."""
    return TensorDict({"observation": torch.randn(*batch, OBS_DIM),
                       "is_init": torch.zeros(*batch, 1, dtype=torch.bool)}, list(batch))


def per_call_us(policy: Callable, td: TensorDict, calls: int) -> float:
    """Microseconds per ``policy(td)``, over ``calls`` calls on the same tensordict."""
    for _ in range(min(50, calls)):
        policy(td)
    start = time.perf_counter()
    for _ in range(calls):
        policy(td)
    return (time.perf_counter() - start) / calls * 1e6


def time_policies(names, sizes, rounds: int, calls: int, batch) -> list[dict]:
    env = SimpleNamespace(action_spec=SPEC)  # all noisy_policy reads of the environment
    rows = []
    for hidden in sizes:
        for name in names:
            torch.manual_seed(0)
            contenders = build(name, hidden, env)
            us = {key: [] for key in contenders}
            with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
                for _ in range(rounds):
                    for key, policy in contenders.items():
                        us[key].append(per_call_us(policy, step_input(batch), calls))
            row = {
                "policy": name,
                "label": LABELS[name],
                "hidden": hidden,
                "network us": statistics.median(us["network"]),
                "before us": statistics.median(us["before"]),
                "after us": statistics.median(us["after"]),
                "ratio": statistics.median(b / a for b, a in zip(us["before"], us["after"], strict=True)),
                "rounds": {key: values for key, values in us.items()},
            }
            rows.append(row)
            print(f"{row['label']:<22} {'-'.join(map(str, hidden)):<8} network {row['network us']:7.1f} us  "
                  f"before {row['before us']:7.1f} us  after {row['after us']:7.1f} us  "
                  f"before/after {row['ratio']:.2f}x", flush=True)
    return rows


def time_collectors(names, hidden, rounds: int, frames: int) -> list[dict]:
    """Frames/s of a ``Collector`` on HalfCheetah-v5 driven by each policy, before and after."""
    from torchrl.collectors import Collector

    from cc_torchrl.envs import make_env

    rows = []
    for name in names:
        env = make_env(ENV_NAME, seed=0)
        torch.manual_seed(0)
        contenders = {k: v for k, v in build(name, hidden, env).items() if k != "network"}
        fps = {key: [] for key in contenders}
        for _ in range(rounds):
            for key, policy in contenders.items():
                collector = Collector(make_env(ENV_NAME, seed=0), policy, frames_per_batch=frames,
                                      total_frames=2 * frames)
                try:
                    batches = iter(collector)
                    next(batches)  # the first batch includes the collector's start
                    start = time.perf_counter()
                    next(batches)
                    fps[key].append(frames / (time.perf_counter() - start))
                finally:
                    collector.shutdown()
        row = {"policy": name, "label": LABELS[name], "hidden": hidden,
               **{f"{key} frames/s": statistics.median(v) for key, v in fps.items()}, "rounds": fps}
        if "before" in fps:
            row["ratio"] = statistics.median(a / b for a, b in zip(fps["after"], fps["before"], strict=True))
        rows.append(row)
        print(f"collector {row['label']:<22} " + "  ".join(f"{k} {statistics.median(v):7.1f} frames/s"
                                                           for k, v in fps.items())
              + (f"  after/before {row['ratio']:.2f}x" if "ratio" in row else ""), flush=True)
    return rows


def markdown(rows: list[dict], collector_rows: list[dict], threads: int, calls: int) -> str:
    """The results as Markdown tables, headed by the command that produced them."""
    command = _report.command("benchmarks.acting_step")
    lines = [
        f"Command: `{command}` (single-environment {ENV_NAME} step: observation 17, action 6; "
        f"ExplorationType.RANDOM, no_grad; {threads} threads; {calls} calls per contender per round, "
        "rounds alternate in one process; median per-round ratio). Before: TorchRL's modules "
        "(AdditiveGaussianModule, the ProbabilisticActor's TanhNormal, OrnsteinUhlenbeckProcessModule); "
        "after: the policies build_policy builds (GaussianExploration, TanhNormalSampler, "
        "OrnsteinUhlenbeckExploration). Network: the actor alone (SD3: SD3Policy; SAC: the head writing "
        "loc and scale).",
        "",
        "| policy | hidden | network us/call | before us/call | after us/call | exploration before us | "
        "exploration after us | before / after |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for row in rows:
        net = row["network us"]
        lines.append(
            f"| {row['label']} | {'-'.join(map(str, row['hidden']))} | {net:.1f} | {row['before us']:.1f} | "
            f"{row['after us']:.1f} | {row['before us'] - net:.1f} | {row['after us'] - net:.1f} | "
            f"{row['ratio']:.2f}x |")
    if collector_rows:
        lines += [
            "",
            f"A torchrl.collectors.Collector on {ENV_NAME} (one environment, "
            f"{'-'.join(map(str, collector_rows[0]['hidden']))} networks), frames/s of one batch after the first:",
            "",
            "| policy | before frames/s | after frames/s | after / before |",
            "| --- | --- | --- | --- |",
        ]
        for row in collector_rows:
            before = f"{row['before frames/s']:.0f}" if "before frames/s" in row else "-"
            ratio = f"{row['ratio']:.2f}x" if "ratio" in row else "-"
            lines.append(f"| {row['label']} | {before} | {row['after frames/s']:.0f} | {ratio} |")
    return "\n".join(lines) + "\n"


def size(text: str) -> list[int]:
    try:
        sizes = [int(s) for s in text.split("-")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a network size; expected e.g. 256-256") from None
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a network size; expected sizes >= 1")
    return sizes


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.acting_step", description=__doc__.splitlines()[0])
    parser.add_argument("--policies", nargs="+", default=list(POLICIES), choices=POLICIES)
    parser.add_argument("--sizes", nargs="+", type=size, default=[[256, 256], [400, 300]],
                        help="hidden sizes, e.g. 256-256 400-300")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--calls", type=int, default=2000, help="per contender per round")
    parser.add_argument("--batch", type=int, nargs="*", default=[],
                        help="the tensordict's batch shape (default: none, a single environment)")
    parser.add_argument("--collector", action="store_true",
                        help=f"also time a real Collector on {ENV_NAME} with each policy (first size)")
    parser.add_argument("--collector-frames", type=int, default=1000, help="frames per timed batch")
    _report.add_common_arguments(parser, "also write the tables here")
    args = _report.parse_args(parser, argv)
    threads = _report.start(args)
    rows = time_policies(args.policies, args.sizes, args.rounds, args.calls, tuple(args.batch))
    collector_rows = []
    if args.collector:
        collector_rows = time_collectors(args.policies, args.sizes[0], args.rounds, args.collector_frames)
    _report.write_results(
        args.json, {"threads": threads, "calls": args.calls, "rows": rows, "collector": collector_rows},
        args.markdown, lambda: markdown(rows, collector_rows, threads, args.calls))


if __name__ == "__main__":
    main()

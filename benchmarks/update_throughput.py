"""Update throughput: cc_torchrl's update step against TorchRL's stock losses, side by side.

One *update* is everything a training step does with a sampled batch: the losses, backward,
the optimizer steps and the target update. For DDPG, TD3 and SAC the baseline is TorchRL's
own loss module given the same networks, driven the way TorchRL's reference scripts drive it
(one forward, one backward of the summed losses, Adam, ``SoftUpdate``), with the actor updated
on every step for both. SD3 has no TorchRL counterpart; its baseline is a plain-PyTorch port of
the authors' update (``SD3Reference`` below).

Two module shapes are timed. ``builders``: the networks of :mod:`cc_torchrl.modules`, driven
by the pipeline's ``UpdateStep``; the same loss with its networks hidden from the raw-tensor
path ("generic": the module path TorchRL's losses take) shows what the fast paths pay.
``user``: the modules TorchRL's examples write -- ``TensorDictModule(nn.Sequential(MLP,
nn.Tanh()))`` actors, ``ValueOperator(MLP)`` critics, a ``ProbabilisticActor`` over
``Sequential(MLP, NormalParamExtractor)`` -- driven through ``forward`` with one plain
``torch.optim.Adam``, as a TorchRL user drives a loss; SD3's baseline there is a naive plain
PyTorch SD3 update on the same sizes (256-256, batch 256, K=50).

Rounds of the contenders alternate in one process and the reported figure is the median of
the per-round ratios, so slow drifts of the machine cancel out. FLOPs per update come from
``torch.utils.flop_counter`` and are compared with the measured matmul peak.

Run from the repository root::

    python -m benchmarks.update_throughput                 # all four, HalfCheetah sizes
    python -m benchmarks.update_throughput --losses sac --rounds 9 --json out.json
    python -m benchmarks.update_throughput --rounds 9 --markdown benchmarks/results/update_throughput.md
    python -m benchmarks.update_throughput --plain --compile   # also hand-written plain PyTorch, compiled
    python -m benchmarks.update_throughput --shapes user        # the modules TorchRL users write
"""

from __future__ import annotations

import argparse
import copy
import math
import platform
import statistics
import time
import warnings

import torch
import torch.nn.functional as F
from tensordict import TensorDict
from torch import nn
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torchrl.data import Bounded
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import DDPGLoss as TorchRLDDPG
from torchrl.objectives import SACLoss as TorchRLSAC
from torchrl.objectives import SoftUpdate
from torchrl.objectives import TD3Loss as TorchRLTD3
from torch.utils.flop_counter import FlopCounterMode

from benchmarks import _report
from cc_torchrl.modules import make_deterministic_actor, make_qvalue, make_tanh_normal_actor
from cc_torchrl.objectives import DDPGLoss, SACLoss, SD3Loss, TD3Loss
from cc_torchrl.objectives.engine import CriticEnsemble
from cc_torchrl.trainers.builders import build_optimizers, build_target_updater
from cc_torchrl.trainers.update import UpdateStep

# HalfCheetah-v5
OBS_DIM, ACT_DIM = 17, 6
#: The speed targets: cc_torchrl against the baseline, eager, per module shape.
TARGETS = {
    "builders": {"ddpg": 1.4, "td3": 1.6, "sac": 1.6, "sd3": 1.3},
    "user": {"ddpg": 1.3, "td3": 1.3, "sac": 1.3, "sd3": 1.0},
}
OPTIM = {"lr": 3e-4, "actor_lr": None, "critic_lr": None, "alpha_lr": None, "critic_weight_decay": 0.0}


class FixedBatch:
    """A stand-in replay buffer that returns the same batch (no sampling cost in the timing)."""

    def __init__(self, batch: TensorDict) -> None:
        self.batch = batch

    def sample(self) -> TensorDict:
        return self.batch.clone(False)


def make_batch(batch_size: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(batch_size, OBS_DIM, generator=g),
            "action": torch.rand(batch_size, ACT_DIM, generator=g) * 2 - 1,
            "next": {
                "observation": torch.randn(batch_size, OBS_DIM, generator=g),
                "reward": torch.randn(batch_size, 1, generator=g),
                "done": torch.zeros(batch_size, 1, dtype=torch.bool),
                "terminated": torch.zeros(batch_size, 1, dtype=torch.bool),
            },
        },
        [batch_size],
    )


SPEC = Bounded(-torch.ones(ACT_DIM), torch.ones(ACT_DIM), (ACT_DIM,))


def networks(name: str, hidden):
    actor = (make_tanh_normal_actor if name == "sac" else make_deterministic_actor)(OBS_DIM, SPEC, hidden_sizes=hidden)
    critics = [make_qvalue(OBS_DIM, ACT_DIM, hidden_sizes=hidden) for _ in range(1 if name == "ddpg" else 2)]
    return actor, critics


class _OpaqueMLP(MLP):
    """An ``MLP`` of another type: the losses do not recognise it, and run it as a module."""


def opaque(module):
    """``module`` with its MLPs hidden from the raw-tensor path (the generic, module path)."""
    for sub in module.modules():
        if type(sub) is MLP:
            sub.__class__ = _OpaqueMLP
    return module


def user_networks(name: str, hidden):
    """The actor and critics as TorchRL's examples write them."""
    if name == "sac":
        body = TensorDictModule(
            nn.Sequential(MLP(in_features=OBS_DIM, out_features=2 * ACT_DIM, num_cells=list(hidden),
                              activation_class=nn.ReLU),
                          NormalParamExtractor()),
            in_keys=["observation"], out_keys=["loc", "scale"],
        )
        actor = ProbabilisticActor(body, in_keys=["loc", "scale"], spec=SPEC, distribution_class=TanhNormal,
                                   distribution_kwargs={"low": SPEC.space.low, "high": SPEC.space.high},
                                   return_log_prob=False)
    else:
        actor = TensorDictModule(
            nn.Sequential(MLP(in_features=OBS_DIM, out_features=ACT_DIM, num_cells=list(hidden), activation_class=nn.ReLU),
                          nn.Tanh()),
            in_keys=["observation"], out_keys=["action"],
        )
    critics = [ValueOperator(MLP(in_features=OBS_DIM + ACT_DIM, out_features=1, num_cells=list(hidden),
                                 activation_class=nn.ReLU),
                             in_keys=["observation", "action"]) for _ in range(1 if name == "ddpg" else 2)]
    return actor, critics


LOSS_KEYS = {"ddpg": ("loss_actor", "loss_value"), "td3": ("loss_actor", "loss_qvalue"),
             "sac": ("loss_actor", "loss_qvalue", "loss_alpha"), "sd3": ("loss_actor", "loss_qvalue")}


def through_forward(loss, name: str, batch: TensorDict):
    """One ``forward``, one backward of the summed losses, one plain Adam, ``SoftUpdate``: a TorchRL user's loop."""
    updater = SoftUpdate(loss, tau=0.005)
    optimizer = torch.optim.Adam(loss.parameters(), lr=3e-4)
    keys = LOSS_KEYS[name]

    def update():
        # ``forward`` itself: ``loss(...)`` is the same call plus nn.Module's hook dispatch, which
        # FLOP counting cannot walk through a loss's TensorDictParams
        out = loss.forward(batch.clone(False))
        optimizer.zero_grad()
        sum(out[k] for k in keys).backward()
        optimizer.step()
        updater.step()

    return update


def ours_user(name: str, hidden, batch: TensorDict):
    """cc_torchrl's loss on the user modules, driven through ``forward``."""
    actor, critics = user_networks(name, hidden)
    cls = {"ddpg": DDPGLoss, "td3": TD3Loss, "sac": SACLoss, "sd3": SD3Loss}[name]
    kwargs = {} if name == "ddpg" else {"action_spec": SPEC}
    loss = cls(actor, critics[0] if name == "ddpg" else critics, **kwargs)
    return through_forward(loss, name, batch)


def torchrl_user(name: str, hidden, batch: TensorDict):
    """TorchRL's loss on the same user modules, driven the same way."""
    actor, critics = user_networks(name, hidden)
    if name == "ddpg":
        loss = TorchRLDDPG(actor, critics[0], delay_actor=True, loss_function="l2")
    elif name == "td3":
        loss = TorchRLTD3(actor, critics, action_spec=SPEC, num_qvalue_nets=2, loss_function="l2")
    else:
        loss = TorchRLSAC(actor, critics, action_spec=SPEC, num_qvalue_nets=2, loss_function="l2")
    return through_forward(loss, name, batch)


def unblocked(update):
    """``update`` with SD3's candidates scored in one pass rather than in blocks (what the blocks pay)."""

    def call():
        saved, CriticEnsemble.rows_per_block = CriticEnsemble.rows_per_block, None
        try:
            update()
        finally:
            CriticEnsemble.rows_per_block = saved

    return call


def ours(name: str, hidden, batch: TensorDict, compile: bool = False, generic: bool = False):
    """cc_torchrl: the loss, the pipeline's optimizers, target updater and UpdateStep (actor every step).

    ``generic``: the same networks hidden from the raw-tensor path (:func:`opaque`).
    """
    actor, critics = networks(name, hidden)
    if generic:
        actor, critics = opaque(actor), [opaque(c) for c in critics]
    cls = {"ddpg": DDPGLoss, "td3": TD3Loss, "sac": SACLoss, "sd3": SD3Loss}[name]
    kwargs = {} if name == "ddpg" else {"action_spec": SPEC}
    loss = cls(actor, critics[0] if name == "ddpg" else critics, **kwargs)
    updater = build_target_updater(loss, {"name": "soft", "tau": 0.005, "interval": 1})
    step = UpdateStep(loss, build_optimizers(loss, OPTIM), updater, policy_delay=1, compile=compile)
    buffer = FixedBatch(batch)
    return lambda: step(buffer)


def torchrl_stock(name: str, hidden, batch: TensorDict):
    """TorchRL's loss, driven as its reference scripts do."""
    actor, critics = networks(name, hidden)
    if name == "ddpg":
        loss = TorchRLDDPG(actor, critics[0], delay_actor=True, loss_function="l2")
        keys = ("loss_actor", "loss_value")
    elif name == "td3":
        loss = TorchRLTD3(actor, critics, action_spec=SPEC, num_qvalue_nets=2, loss_function="l2")
        keys = ("loss_actor", "loss_qvalue")
    else:
        loss = TorchRLSAC(actor, critics, action_spec=SPEC, num_qvalue_nets=2, loss_function="l2")
        keys = ("loss_actor", "loss_qvalue", "loss_alpha")
    updater = SoftUpdate(loss, tau=0.005)
    optimizer = torch.optim.Adam(loss.parameters(), lr=3e-4)

    def update():
        out = loss(batch.clone(False))
        optimizer.zero_grad()
        sum(out[k] for k in keys).backward()
        optimizer.step()
        updater.step()

    return update


class _MLP(nn.Sequential):
    def __init__(self, sizes):
        layers = []
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
            layers.append(nn.Linear(a, b))
            if i < len(sizes) - 2:
                layers.append(nn.ReLU())
        super().__init__(*layers)


class PlainUpdate:
    """The same update hand-written in plain PyTorch: raw tensors, no tensordicts, no checks.

    Stacked critics run as one batched matmul per layer, Adam is fused and the soft target
    update one ``torch._foreach_lerp_``; there is no priority write, no diagnostics and no
    non-finite guard. It is the eager cost of the arithmetic alone, a reference for how much
    of a loss module's time is the formula and how much the rest.
    """

    def __init__(self, name: str, hidden, batch: TensorDict, gamma=0.99, tau=0.005):
        self.name, self.gamma, self.tau = name, gamma, tau
        members = 1 if name == "ddpg" else 2
        out = 2 * ACT_DIM if name == "sac" else ACT_DIM
        self.actor = self._layers([OBS_DIM, *hidden, out], None)
        self.critic = self._layers([OBS_DIM + ACT_DIM, *hidden, 1], members)
        self.target_critic = [p.detach().clone() for p in self.critic]
        self.target_actor = [p.detach().clone() for p in self.actor]
        self.optimizers = [torch.optim.Adam(self.critic, lr=3e-4, fused=True),
                           torch.optim.Adam(self.actor, lr=3e-4, fused=True)]
        self.log_alpha = torch.zeros((), requires_grad=True)
        if name == "sac":
            self.optimizers.append(torch.optim.Adam([self.log_alpha], lr=3e-4, fused=True))
        self.s, self.a = batch["observation"], batch["action"]
        self.r, self.s2 = batch["next", "reward"].squeeze(-1), batch["next", "observation"]
        self.not_done = 1.0 - batch["next", "terminated"].squeeze(-1).float()

    @staticmethod
    def _layers(sizes, members):
        params = []
        for a, b in zip(sizes[:-1], sizes[1:], strict=True):
            shape = (b, a) if members is None else (members, b, a)
            params += [((torch.rand(shape) * 2 - 1) / math.sqrt(a)).requires_grad_(),
                       ((torch.rand(shape[:-1]) * 2 - 1) / math.sqrt(a)).requires_grad_()]
        return params

    @staticmethod
    def _mlp(x, p):
        for i in range(0, len(p), 2):
            x = torch.addmm(p[i + 1], x, p[i].t())
            x = torch.relu_(x) if i + 2 < len(p) else x
        return x

    @staticmethod
    def _q(s, a, p):
        x = torch.cat([s, a], -1).expand(p[0].shape[0], -1, -1)
        for i in range(0, len(p), 2):
            x = torch.baddbmm(p[i + 1].unsqueeze(-2), x, p[i].mT)
            x = torch.relu_(x) if i + 2 < len(p) else x
        return x.squeeze(-1)

    def _sample(self, s, p):
        loc, raw = self._mlp(s, p).chunk(2, -1)
        scale = F.softplus(raw + 0.5413) + 1e-4
        eps = torch.randn_like(loc)
        u = loc + scale * eps
        log_prob = (-0.5 * eps**2 - scale.log() - 0.5 * math.log(2 * math.pi)
                    - 2 * (math.log(2) - u - F.softplus(-2 * u))).sum(-1)
        return u.tanh(), log_prob

    def _step(self, optimizer, loss):
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    def __call__(self):
        alpha = self.log_alpha.detach().exp()
        with torch.no_grad():
            if self.name == "sac":
                a2, log_prob2 = self._sample(self.s2, self.actor)
                v2 = self._q(self.s2, a2, self.target_critic).amin(0) - alpha * log_prob2
            else:
                a2 = self._mlp(self.s2, self.target_actor).tanh()
                if self.name == "td3":
                    a2 = (a2 + (0.2 * torch.randn_like(a2)).clamp(-0.5, 0.5)).clamp(-1, 1)
                v2 = self._q(self.s2, a2, self.target_critic).amin(0)
            y = self.r + self.gamma * self.not_done * v2
        self._step(self.optimizers[0], ((self._q(self.s, self.a, self.critic) - y) ** 2).mean(-1).sum())
        frozen = [p.detach() for p in self.critic]
        if self.name == "sac":
            a, log_prob = self._sample(self.s, self.actor)
            actor_loss = (alpha * log_prob - self._q(self.s, a, frozen).amin(0)).mean()
            self._step(self.optimizers[1], actor_loss)
            self._step(self.optimizers[2], -(self.log_alpha * (log_prob.detach() - ACT_DIM)).mean())
        else:
            first = [p[:1] for p in frozen]  # DDPG's one critic, TD3's critic 1
            self._step(self.optimizers[1], -self._q(self.s, self._mlp(self.s, self.actor).tanh(), first)[0].mean())
        with torch.no_grad():
            torch._foreach_lerp_(self.target_critic, frozen, self.tau)
            if self.name != "sac":
                torch._foreach_lerp_(self.target_actor, [p.detach() for p in self.actor], self.tau)


class SD3Reference:
    """A plain-PyTorch port of the authors' SD3 update (two pairs, K candidates, no IS).

    Each call trains pair 1 and then pair 2, as the reference's ``train`` does (here both on
    the same batch, so that both contenders see the same data).
    """

    def __init__(self, hidden, batch: TensorDict, num_samples=50, beta=0.05, tau=0.005, gamma=0.99):
        sizes_a, sizes_c = [OBS_DIM, *hidden, ACT_DIM], [OBS_DIM + ACT_DIM, *hidden, 1]
        self.actors = [_MLP(sizes_a) for _ in range(2)]
        self.critics = [_MLP(sizes_c) for _ in range(2)]
        self.actor_targets = [copy.deepcopy(m) for m in self.actors]
        self.critic_targets = [copy.deepcopy(m) for m in self.critics]
        self.actor_opts = [torch.optim.Adam(m.parameters(), lr=3e-4) for m in self.actors]
        self.critic_opts = [torch.optim.Adam(m.parameters(), lr=3e-4) for m in self.critics]
        self.k, self.beta, self.tau, self.gamma = num_samples, beta, tau, gamma
        b = batch
        self.s, self.a = b["observation"], b["action"]
        self.r, self.s2 = b["next", "reward"], b["next", "observation"]
        self.not_done = 1.0 - b["next", "terminated"].float()

    def q(self, net, s, a):
        return net(torch.cat([s, a], -1))

    def softmax(self, q):
        e = torch.exp(self.beta * (q - q.max(1, keepdim=True).values))
        return ((q * e).sum(1) / e.sum(1)).unsqueeze(1)

    def train_one(self, i):
        with torch.no_grad():
            next_action = torch.tanh(self.actor_targets[i](self.s2))
            noise = (torch.randn(self.a.shape[0], self.k, ACT_DIM) * 0.2).clamp(-0.5, 0.5)
            s2 = self.s2.unsqueeze(1).expand(-1, self.k, -1)
            a2 = (next_action.unsqueeze(1) + noise).clamp(-1, 1)
            next_q = torch.min(self.q(self.critic_targets[0], s2, a2), self.q(self.critic_targets[1], s2, a2))
            target = self.r + self.not_done * self.gamma * self.softmax(next_q.squeeze(-1))
        critic_loss = F.mse_loss(self.q(self.critics[i], self.s, self.a), target)
        self.critic_opts[i].zero_grad()
        critic_loss.backward()
        self.critic_opts[i].step()
        actor_loss = -self.q(self.critics[i], self.s, torch.tanh(self.actors[i](self.s))).mean()
        self.actor_opts[i].zero_grad()
        actor_loss.backward()
        self.actor_opts[i].step()
        with torch.no_grad():
            for net, target_net in ((self.actors[i], self.actor_targets[i]), (self.critics[i], self.critic_targets[i])):
                for p, tp in zip(net.parameters(), target_net.parameters(), strict=True):
                    tp.data.copy_(self.tau * p.data + (1 - self.tau) * tp.data)

    def __call__(self):
        self.train_one(0)
        self.train_one(1)


def rate(fn, seconds: float) -> float:
    """Updates per second of ``fn`` over about ``seconds``."""
    fn()
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        fn()
        n += 1
    return n / (time.perf_counter() - start)


def flops(fn) -> int:
    counter = FlopCounterMode(display=False)
    with counter:
        fn()
    return counter.get_total_flops()


def matmul_peak(size: int = 1024, seconds: float = 1.0) -> float:
    """Measured float32 matmul throughput of this machine, FLOP/s."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    return 2 * size**3 * rate(lambda: a @ b, seconds)


def markdown(rows: list[dict], peak: float, threads: int) -> str:
    """The results as a Markdown table, headed by the command that produced them."""
    command = _report.command("benchmarks.update_throughput")
    extra = [k for k in ("cc_torchrl generic", "cc_torchrl unblocked", "cc_torchrl compiled", "plain PyTorch")
             if any(f"{k} updates/s" in row for row in rows)]
    head = ["loss", "modules", "baseline", "batch", "hidden", "GFLOP / update", "cc_torchrl updates/s",
            "baseline updates/s"]
    head += [f"{k} updates/s" for k in extra]
    head += ["ratio", "target", "share of the matmul peak"]
    lines = [
        f"Command: `{command}` (HalfCheetah-v5 sizes; eager unless marked compiled; {threads} threads; "
        "one update = losses, backward, optimizer steps, target update, actor every step for both "
        "contenders; rounds alternate in one process; median per-round ratio). Modules `builders`: "
        "cc_torchrl.modules' networks through the pipeline's UpdateStep (`generic`: the same networks "
        "on the module path, without the raw-tensor fast paths; `unblocked`: SD3's candidates scored in one "
        "pass instead of blocks of 2048 rows); `user`: the modules TorchRL's examples "
        "write, through `forward` with one plain Adam, for both contenders.",
        "",
        "| " + " | ".join(head) + " |",
        "| " + " | ".join("---" for _ in head) + " |",
    ]
    for row in rows:
        cells = [row["loss"].upper(), row["modules"], row["baseline"], str(row["batch"]),
                 "-".join(map(str, row["hidden"])),
                 f"{row['gflop_per_update']:.2f}", f"{row['cc_torchrl updates/s']:.1f}",
                 f"{row['baseline updates/s']:.1f}"]
        cells += [f"{row[f'{k} updates/s']:.1f}" if f"{k} updates/s" in row else "-" for k in extra]
        cells += [f"{row['ratio']:.2f}x", f"{TARGETS[row['modules']][row['loss']]}x", f"{row['peak_fraction']:.0%}"]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", f"Matmul peak measured in the same process (float32, 1024-cube): {peak / 1e9:.0f} GFLOP/s."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.update_throughput",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--losses", nargs="+", default=["ddpg", "td3", "sac", "sd3"])
    parser.add_argument("--shapes", nargs="+", default=["builders", "user"], choices=["builders", "user"],
                        help="which module shapes to time (see the module docstring)")
    parser.add_argument("--no-generic", action="store_true", help="skip the generic-path contender (builders)")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=2.0, help="per contender per round")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    parser.add_argument("--sd3-batch-size", type=int, default=100, help="the SD3 paper's")
    parser.add_argument("--sd3-hidden", type=int, nargs="+", default=[400, 300], help="the SD3 paper's")
    parser.add_argument("--compile", action="store_true", help="also time cc_torchrl with torch.compile")
    parser.add_argument("--plain", action="store_true",
                        help="also time the same update hand-written in plain PyTorch (DDPG, TD3, SAC)")
    parser.add_argument("--json", default=None)
    parser.add_argument("--markdown", default=None, help="also write the table here")
    args = _report.parse_args(parser, argv)
    warnings.filterwarnings("ignore")
    torch.manual_seed(0)
    peak = matmul_peak()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {platform.processor() or platform.machine()}; "
          f"matmul peak {peak / 1e9:.0f} GFLOP/s")
    rows = []
    for shape, name in ((shape, name) for shape in args.shapes for name in args.losses):
        sd3 = name == "sd3"
        user = shape == "user"
        # the SD3 paper's sizes for the builders' row; the user row keeps everyone's 256-256, batch 256
        hidden = args.sd3_hidden if sd3 and not user else args.hidden
        batch = make_batch(args.sd3_batch_size if sd3 and not user else args.batch_size)
        if user:
            contenders = {"cc_torchrl": ours_user(name, hidden, batch)}
            contenders["baseline"] = SD3Reference(hidden, batch) if sd3 else torchrl_user(name, hidden, batch)
            if sd3:
                contenders["cc_torchrl unblocked"] = unblocked(contenders["cc_torchrl"])
        else:
            contenders = {"cc_torchrl": ours(name, hidden, batch)}
            contenders["baseline"] = SD3Reference(hidden, batch) if sd3 else torchrl_stock(name, hidden, batch)
            if not args.no_generic:
                contenders["cc_torchrl generic"] = ours(name, hidden, batch, generic=True)
            if sd3:
                contenders["cc_torchrl unblocked"] = unblocked(contenders["cc_torchrl"])
            if args.compile:
                contenders["cc_torchrl compiled"] = ours(name, hidden, batch, compile=True)
            if args.plain and not sd3:
                contenders["plain PyTorch"] = PlainUpdate(name, hidden, batch)
        rates = {k: [] for k in contenders}
        for _ in range(args.rounds):
            for key, fn in contenders.items():
                rates[key].append(rate(fn, args.seconds))
        work = flops(contenders["cc_torchrl"])
        row = {
            "loss": name,
            "modules": shape,
            "baseline": ("naive SD3 update, plain PyTorch" if user else "authors' update, plain PyTorch") if sd3
            else "TorchRL stock loss",
            "batch": batch.shape[0],
            "hidden": hidden,
            "gflop_per_update": work / 1e9,
            **{f"{k} updates/s": statistics.median(v) for k, v in rates.items()},
            "ratio": statistics.median(o / b for o, b in zip(rates["cc_torchrl"], rates["baseline"], strict=True)),
        }
        best = max(statistics.median(v) for k, v in rates.items()
                   if k.startswith("cc_torchrl") and k not in ("cc_torchrl generic", "cc_torchrl unblocked"))
        row["peak_fraction"] = best * work / peak
        rows.append(row)
        print(f"{name:<5} {shape:<8} {row['baseline']:<31} batch {row['batch']:<4} {row['gflop_per_update']:.2f} GFLOP  "
              + "  ".join(f"{k} {statistics.median(v):6.1f}/s" for k, v in rates.items())
              + f"  ratio {row['ratio']:.2f}x  peak {row['peak_fraction']:.0%}", flush=True)
    threads = torch.get_num_threads()
    _report.write_results(args.json, {"peak_gflops": peak / 1e9, "threads": threads, "rows": rows},
                          args.markdown, lambda: markdown(rows, peak, threads))


if __name__ == "__main__":
    main()

"""Tables of what each loss reads, writes and logs, and of its defaults, generated at build time.

Directives (the argument is a loss class of :mod:`cc_torchrl.objectives`):

``.. cc-loss-keys:: TD3Loss``
    The tensordict keys the loss reads and writes, with the name ``set_keys`` renames each by.
    The loss is built on tiny networks and run on a tiny batch, so the tables are what the
    code does, not what someone remembered.

``.. cc-loss-outputs:: TD3Loss``
    Every entry of ``forward``'s output, its shape on a batch of 4 and its meaning, and
    which of them ``cc-train`` logs (found by running one :class:`~cc_torchrl.trainers.UpdateStep`).

``.. cc-loss-defaults:: TD3Loss td3``
    Each constructor keyword with its default next to the ``loss`` config option's default
    (:data:`cc_torchrl.configs.GROUP_SCHEMAS`), and the config keys the pipeline reads itself.

``.. cc-sd3-beta::``
    The SD3 paper's per-task inverse temperature, from :data:`cc_torchrl.objectives.SD3_BETA`.

An output key without an entry in ``MEANINGS`` below is reported as a warning, so a new
diagnostic cannot reach the docs without a description.
"""

from __future__ import annotations

import dataclasses
import inspect
import re
import warnings

import torch
from docutils import nodes
from docutils.statemachine import StringList
from sphinx.application import Sphinx
from sphinx.util import logging
from sphinx.util.docutils import SphinxDirective
from tensordict import TensorDict

import cc_torchrl.objectives as objectives
from cc_torchrl.configs import GROUP_SCHEMAS
from cc_torchrl.objectives.common import ActorCriticLoss
from cc_torchrl.algorithms import ALGORITHMS
from cc_torchrl.trainers.builders import PIPELINE_LOSS_KEYS
from config_reference import field_default, yaml_value

logger = logging.getLogger(__name__)

#: What each output entry of the losses means.
MEANINGS = {
    "loss_actor": "the actor's loss (SD3: both actors' losses, summed)",
    "loss_qvalue": "the critics' loss, summed over the ensemble, averaged over the batch",
    "loss_value": "the critic's loss, averaged over the batch (TorchRL's DDPG name)",
    "loss_alpha": "the temperature's loss",
    "alpha": "the temperature :math:`\\alpha` in use",
    "entropy": ":math:`-\\log\\pi(\\tilde a|s)` averaged over the batch: an estimate of the policy's entropy",
    "log_std_mean": "mean log standard deviation of the Gaussian before the tanh",
    "target_value": "the Bellman target :math:`y`, one per sample (SD3: one per critic)",
    "pred_value": ":math:`Q(s, a)` of the batch's actions, one per sample (TD3, SD3: one per critic)",
    "pred_value_max": "largest :math:`Q(s, a)` in the batch",
    "target_value_max": "largest target :math:`y` in the batch",
    "next_state_value": "the next-state value that enters :math:`y`, one per sample (SD3: one per critic)",
    "q_mean": "mean of :math:`Q_i(s, a)` over the batch and the ensemble",
    "q_max": "largest :math:`Q_i(s, a)` in the batch",
    "q_min": "smallest :math:`Q_i(s, a)` in the batch",
    "q_gap": "mean over the batch of :math:`\\max_i Q_i(s, a) - \\min_i Q_i(s, a)`: how far the twin critics disagree",
    "target_mean": "mean of the target :math:`y`",
    "td_error_mean": "mean of :math:`\\max_i |Q_i(s, a) - y|`, the priority written into the batch",
    "state_action_value_actor": "mean Q value of the actor's own action, the quantity the actor maximizes",
    "effective_samples": "mean effective number of candidates :math:`1/\\sum_k p_k^2` of the softmax weights "
    "(:math:`K` when they are uniform, 1 when one candidate takes all)",
}

#: Where each renamable key lives and what the loss does with it.
KEY_ROLES = {
    "action": ("root", "read; the actors' output"),
    "state_action_value": ("critic output", "internal"),
    "priority": ("root", "written"),
    "reward": ('``"next"``', "read"),
    "done": ('``"next"``', "read by TD(1) and TD(lambda) to cut trajectories; never stops bootstrapping"),
    "value": ("estimator input", "internal: where the soft next-state value is handed to the value estimator"),
    "log_prob": ("actor output", "the actor's log-probability key (TorchRL's name; not read from the batch)"),
    "terminated": ('``"next"``', "read"),
    "priority_weight": ("root", "read when present"),
}

#: What the pipeline does with the ``loss`` keys that are not constructor arguments.
PIPELINE_NOTES = {
    "name": "which loss class",
    "gamma": "``make_value_estimator(gamma=...)``",
    "policy_delay": "``UpdateStep(policy_delay=...)``",
    "n_step": "the collector's ``postproc``: :class:`~cc_torchrl.data.NStepTransitions` (TorchRL's ``MultiStep``)",
    "exploration_noise": "std of the acting policy's Gaussian noise (action scales)",
    "sequential": "``UpdateStep(sequential=...)``",
    "exploration": "the acting policy's noise: Gaussian or Ornstein-Uhlenbeck",
    "ou_theta": "the OU process's mean reversion",
    "ou_sigma": "the OU process's scale (action scales)",
}

SPEC_DIM, OBS_DIM, BATCH = 2, 3, 4


def loss_class(name: str) -> type[ActorCriticLoss]:
    cls = getattr(objectives, name, None)
    if not (isinstance(cls, type) and issubclass(cls, ActorCriticLoss)):
        raise ValueError(f"{name!r} is not a loss of cc_torchrl.objectives")
    return cls


def tiny_loss(cls: type[ActorCriticLoss]) -> ActorCriticLoss:
    """``cls`` on 8-unit networks, for a 3-dimensional observation and 2-dimensional action."""
    from torchrl.data import Bounded

    from cc_torchrl.modules import make_deterministic_actor, make_qvalue, make_tanh_normal_actor

    spec = Bounded(-torch.ones(SPEC_DIM), torch.ones(SPEC_DIM), (SPEC_DIM,))
    make_actor = make_tanh_normal_actor if cls is objectives.SACLoss else make_deterministic_actor
    kwargs = {"action_spec": spec}
    if cls is objectives.SD3Loss:
        kwargs["num_samples"] = 4
    loss = cls(make_actor(OBS_DIM, spec, hidden_sizes=(8,)), make_qvalue(OBS_DIM, SPEC_DIM, hidden_sizes=(8,)), **kwargs)
    loss.make_value_estimator(gamma=0.99)
    return loss


def tiny_batch(n: int = BATCH) -> TensorDict:
    def flag():
        return torch.zeros(n, 1, dtype=torch.bool)

    return TensorDict(
        {
            "observation": torch.randn(n, OBS_DIM),
            "action": torch.rand(n, SPEC_DIM) * 2 - 1,
            ("next", "observation"): torch.randn(n, OBS_DIM),
            ("next", "reward"): torch.randn(n, 1),
            ("next", "done"): flag(),
            ("next", "terminated"): flag(),
        },
        [n],
    )


def logged_keys(cls: type[ActorCriticLoss]) -> set[str]:
    """The metric names one update step of ``cc-train`` returns (and the logger writes)."""
    from cc_torchrl.data import make_replay_buffer
    from cc_torchrl.objectives import PairSoftUpdate
    from cc_torchrl.trainers import UpdateStep, build_optimizers

    loss = tiny_loss(cls)
    optim = {"lr": 1e-3, "actor_lr": None, "critic_lr": None, "alpha_lr": None, "critic_weight_decay": 0.0}
    updater = PairSoftUpdate(loss, tau=0.5) if cls is objectives.SD3Loss else None
    if updater is None:
        from torchrl.objectives import SoftUpdate

        updater = SoftUpdate(loss, tau=0.5)
    step = UpdateStep(loss, build_optimizers(loss, optim), updater, policy_delay=1)
    buffer = make_replay_buffer(size=16, batch_size=BATCH)
    buffer.extend(tiny_batch(16))
    return set(step(buffer).keys())


def key_docs() -> dict[str, str]:
    """The ``Attributes:`` of :class:`ActorCriticLoss._AcceptedKeys`, one line each."""
    doc = inspect.getdoc(ActorCriticLoss._AcceptedKeys) or ""
    section = doc.split("Attributes:", 1)[-1]
    out: dict[str, str] = {}
    current = None
    for line in section.splitlines():
        match = re.match(r"^    (\w+): (.*)$", line)
        if match:
            current = match.group(1)
            out[current] = match.group(2).strip()
        elif current and line.startswith("        "):
            out[current] += " " + line.strip()
    return out


def _table(header: list[str], rows: list[list[str]], widths: str) -> list[str]:
    out = [".. list-table::", "   :header-rows: 1", f"   :widths: {widths}", ""]
    for row in [header, *rows]:
        out.append(f"   * - {row[0]}")
        out.extend(f"     - {cell}" for cell in row[1:])
    out.append("")
    return out


def _key(key) -> str:
    return f"``{key!r}``" if isinstance(key, tuple) else f'``"{key}"``'


class _LossDirective(SphinxDirective):
    required_arguments = 1
    optional_arguments = 1

    def lines(self, cls: type[ActorCriticLoss]) -> list[str]:
        raise NotImplementedError

    def run(self) -> list[nodes.Node]:
        try:
            cls = loss_class(self.arguments[0])
        except ValueError as err:
            raise self.error(str(err)) from None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "no target network updater" and the like
            torch.manual_seed(0)
            text = self.lines(cls)
        container = nodes.Element()
        self.state.nested_parse(StringList(text, source=f"<{self.name} {cls.__name__}>"), self.content_offset, container)
        return container.children


class LossKeys(_LossDirective):
    def lines(self, cls):
        loss = tiny_loss(cls)
        docs = key_docs()
        rows = []
        for field in dataclasses.fields(loss.tensor_keys):
            where, role = KEY_ROLES.get(field.name, ("", ""))
            if not role:
                logger.warning("loss reference: tensor key %r has no entry in KEY_ROLES", field.name,
                               type="cc_loss", subtype="undocumented")
            rows.append([f"``{field.name}``", _key(getattr(loss.tensor_keys, field.name)), where, role,
                         docs.get(field.name, "")])
        out = [f"Keys renamed with ``{cls.__name__}.set_keys(<name>=...)``:", ""]
        out += _table(["name", "default", "where", "use", "description"], rows, "16 16 12 14 42")
        td = tiny_batch()
        before = set(td.keys(True, True))
        loss(td)
        written = sorted(set(td.keys(True, True)) - before, key=str)
        reads = ", ".join(_key(k) for k in loss.in_keys)
        out += [
            f"With the default networks of :mod:`cc_torchrl.modules`, ``{cls.__name__}.in_keys`` is {reads}: "
            "the observation keys come from the actor's and critic's ``in_keys`` (build the networks "
            "with other keys to change them) and are read at the root and under ``\"next\"``. "
            f"``forward`` writes {', '.join(_key(k) for k in written)} into the input tensordict.",
            "",
        ]
        return out


class LossOutputs(_LossDirective):
    def lines(self, cls):
        loss = tiny_loss(cls)
        out_td = loss(tiny_batch())
        logged = logged_keys(cls)
        rows = []
        for key in out_td.keys():
            text = MEANINGS.get(key)
            if text is None:
                logger.warning("loss reference: %s outputs %r, which MEANINGS does not describe",
                               cls.__name__, key, type="cc_loss", subtype="undocumented")
                text = ""
            shape = tuple(out_td[key].shape)
            shape_text = "scalar" if not shape else f"``{list(shape)}``"
            kind = "loss" if key.startswith("loss_") else ("per sample" if shape else "diagnostic (detached)")
            rows.append([f"``{key}``", shape_text, kind, f"``train/{key}``" if key in logged else "—", text])
        extra = sorted(logged - set(out_td.keys()))
        for key in extra:
            if key not in MEANINGS:
                logger.warning("loss reference: the update step logs %r, which MEANINGS does not describe", key,
                               type="cc_loss", subtype="undocumented")
            rows.append([f"``{key}``", "scalar", "update step", f"``train/{key}``", MEANINGS.get(key, "")])
        out = [f"The output of ``{cls.__name__}.forward`` on a batch of {BATCH} (the last column: the name "
               "``cc-train``'s logger writes it under; per-sample entries are not logged):", ""]
        out += _table(["entry", "shape", "kind", "logged as", "meaning"], rows, "18 10 14 16 42")
        return out


class LossDefaults(_LossDirective):
    required_arguments = 2
    optional_arguments = 0

    def lines(self, cls):
        option = self.arguments[1]
        schema = GROUP_SCHEMAS["loss"].get(option)
        if schema is None:
            raise self.error(f"{option!r} is not an option of the loss group")
        config = {f.name: f for f in dataclasses.fields(schema)}

        def config_default(name):
            return f"``loss.{name}={yaml_value(field_default(config[name]))}``"

        rows = []
        params = inspect.signature(cls).parameters
        for name, param in params.items():
            if param.kind is not inspect.Parameter.KEYWORD_ONLY:
                continue
            default = "required" if param.default is inspect.Parameter.empty else f"``{param.default!r}``"
            in_config = config_default(name) if name in config else "—"
            note = "fraction of the action scale in the config, action units in the constructor" \
                if name in ALGORITHMS[option].noise_keys else ""
            if name == "action_spec":
                note = "the environment's action spec"
            rows.append([f"``{name}``", default, in_config, note])
        for name in config:
            if name in params:
                continue
            if name not in PIPELINE_LOSS_KEYS | ALGORITHMS[option].pipeline_keys:
                logger.warning("loss reference: loss.%s is neither a %s argument nor a pipeline key",
                               name, cls.__name__, type="cc_loss", subtype="schema")
            note = PIPELINE_NOTES.get(name)
            if note is None:
                logger.warning("loss reference: pipeline key loss.%s has no entry in PIPELINE_NOTES", name,
                               type="cc_loss", subtype="undocumented")
            rows.append(["—", "—", config_default(name), f"pipeline: {note or ''}"])
        out = [f"``{cls.__name__}``'s keyword arguments and the ``loss={option}`` config:", ""]
        out += _table(["keyword", "constructor default", "cc-train default", "note"], rows, "22 20 30 28")
        return out


class SD3BetaTable(SphinxDirective):
    """``.. cc-sd3-beta::``: the paper's per-task beta, from ``cc_torchrl.objectives.SD3_BETA``."""

    def run(self) -> list[nodes.Node]:
        rows = [[f"``{task}``", f"``{beta:g}``"] for task, beta in objectives.SD3_BETA.items()]
        text = _table(["task", "beta"], rows, "60 40")
        container = nodes.Element()
        self.state.nested_parse(StringList(text, source="<cc-sd3-beta>"), self.content_offset, container)
        return container.children


def sequential_crosstalk() -> dict[str, float]:
    """How far one sequential pass on pair 0 moves pair 1's parameters, per network.

    Runs three sequential :class:`~cc_torchrl.trainers.UpdateStep` calls on a tiny SD3 (so
    that the optimizers have state), then one pass on pair 0, and returns the largest change
    of pair 1's actor and critic parameters.
    """
    from cc_torchrl.data import make_replay_buffer
    from cc_torchrl.objectives import PairSoftUpdate
    from cc_torchrl.trainers import UpdateStep, build_optimizers

    loss = tiny_loss(objectives.SD3Loss)
    optim = {"lr": 1e-3, "actor_lr": None, "critic_lr": None, "alpha_lr": None, "critic_weight_decay": 0.0}
    step = UpdateStep(loss, build_optimizers(loss, optim), PairSoftUpdate(loss, tau=0.005), sequential=True)
    buffer = make_replay_buffer(size=64, batch_size=8)
    buffer.extend(tiny_batch(64))
    for _ in range(3):
        step(buffer)
    groups = {"actor": loss.actor_network_params, "critic": loss.qvalue_network_params}
    before = {name: [p.detach().clone() for p in params.values(True, True)] for name, params in groups.items()}
    step._pass(buffer, buffer.sample(), 0, True)
    return {
        name: max(float((p[1] - b[1]).abs().max()) for p, b in zip(params.values(True, True), before[name]))
        for name, params in groups.items()
    }


class SD3SequentialCheck(SphinxDirective):
    """``.. cc-sd3-sequential-check::``: whether a sequential pass leaves the other pair alone."""

    def run(self) -> list[nodes.Node]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.manual_seed(0)
            moved = sequential_crosstalk()
        if all(v == 0.0 for v in moved.values()):
            text = ("Checked when these docs were built: a sequential pass on pair 1 leaves pair 2's "
                    "actor and critic parameters exactly as they were.")
        else:
            changes = ", ".join(f"the {name} by up to {v:.1e}" for name, v in moved.items() if v)
            text = ("Checked when these docs were built: a sequential pass on pair 1 also moves pair 2's "
                    f"parameters ({changes}, after three updates at learning rate :math:`10^{{-3}}`). Both "
                    "pairs' parameters are stacked in one tensor per layer with one Adam optimizer per "
                    "network, so the pair whose gradient is zero in a pass still takes Adam's momentum step; "
                    "the reference's separate optimizers do not. Until each pair has its own optimizer "
                    "state, ``sequential=true`` reproduces the reference's batches and target updates, "
                    "not its optimizer steps.")
        container = nodes.Element()
        self.state.nested_parse(StringList([text, ""], source="<cc-sd3-sequential-check>"),
                                self.content_offset, container)
        return container.children


def setup(app: Sphinx) -> dict:
    app.add_directive("cc-sd3-sequential-check", SD3SequentialCheck)
    app.add_directive("cc-sd3-beta", SD3BetaTable)
    app.add_directive("cc-loss-keys", LossKeys)
    app.add_directive("cc-loss-outputs", LossOutputs)
    app.add_directive("cc-loss-defaults", LossDefaults)
    return {"parallel_read_safe": True, "parallel_write_safe": True}

"""The contract every cc_torchrl loss keeps (docs/architecture.rst, "The loss contract").

Each loss's test class inherits :class:`LossContract` and fills in ``make_loss`` and
``reference``; every test here then runs against that loss.
"""

from __future__ import annotations

import pytest
import torch
from torchrl.objectives import HardUpdate, SoftUpdate, ValueEstimators
from torchrl.objectives.value import TD0Estimator

from tests.objectives.helpers import DEFAULT_KEYS, LOSS_KEYS, RENAMED_KEYS, columns, make_batch, raw_critic

ATOL = 1e-5
DIAGNOSTICS = ("q_mean", "q_max", "q_min", "target_mean", "td_error_mean")


def seeded(fn, *args, seed: int = 0, **kwargs):
    torch.manual_seed(seed)
    return fn(*args, **kwargs)


def perturb_targets(loss, scale: float = 0.05) -> None:
    """Move the target weights away from the online ones, so that mixing them up shows."""
    g = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for name, buf in loss.named_buffers():
            if name.startswith("target_") and name.endswith(("weight", "bias")):
                buf.add_(scale * torch.randn(buf.shape, generator=g))


def total_loss(out) -> torch.Tensor:
    return sum(v for k, v in out.items() if k.startswith("loss_"))


def passes(loss, td) -> dict[str, torch.Tensor]:
    """Every loss term with the metadata of ``value_loss``, ``actor_loss`` (and SAC's ``alpha_loss``).

    Run in ``forward``'s order, so that one seed gives ``forward``'s draws.
    """
    critic_key = "loss_value" if loss.critic_name == "value_network" else "loss_qvalue"
    loss_critic, out = loss.value_loss(td)
    out = {**out, critic_key: loss_critic}
    loss_actor, actor_meta = loss.actor_loss(td)
    out.update(actor_meta, loss_actor=loss_actor)
    if hasattr(loss, "alpha_loss"):
        loss_alpha, alpha_meta = loss.alpha_loss(out.pop("log_prob"), td)
        out.update(alpha_meta, loss_alpha=loss_alpha)
    return out


class LossContract:
    """Shared checks; subclasses set ``critic_loss_key`` and implement the two hooks."""

    critic_loss_key = "loss_qvalue"
    extra_loss_keys: tuple[str, ...] = ()
    extra_diagnostics: tuple[str, ...] = ()

    def make_loss(self, keys=DEFAULT_KEYS, **kwargs):  # pragma: no cover - abstract
        raise NotImplementedError

    def reference(self, loss, td, seed: int) -> dict[str, torch.Tensor]:  # pragma: no cover - abstract
        """Hand-computed ``loss_actor``, critic loss and ``target_value`` for ``seeded(passes, loss, td)``."""
        raise NotImplementedError

    def set_loss_keys(self, loss, keys):
        loss.set_keys(**{k: keys[k] for k in LOSS_KEYS})

    # -- the formula ---------------------------------------------------------------------

    def test_matches_reference_computation(self):
        loss = self.make_loss()
        perturb_targets(loss)
        td = make_batch()
        out = seeded(passes, loss, td.clone(), seed=3)
        expected = self.reference(loss, td.clone(), seed=3)
        for key, value in expected.items():
            torch.testing.assert_close(out[key], value, atol=ATOL, rtol=1e-5, msg=lambda m: f"{key}: {m}")

    # -- outputs -------------------------------------------------------------------------

    def test_output_keys_and_detached_diagnostics(self):
        loss = self.make_loss()
        out = seeded(passes, loss, make_batch())
        expected = {"loss_actor", self.critic_loss_key, *self.extra_loss_keys, "target_value", "next_state_value"}
        assert expected <= set(out.keys())
        for key in (*DIAGNOSTICS, *self.extra_diagnostics):
            assert out[key].shape == () and not out[key].requires_grad, key
            assert torch.isfinite(out[key]), key

    def test_forward_returns_out_keys_from_the_same_pass(self):
        loss = self.make_loss()
        out = seeded(loss, make_batch())
        assert list(out.keys()) == list(loss.out_keys)
        full = seeded(passes, loss, make_batch())
        for key in out.keys():
            if key in full:
                torch.testing.assert_close(out[key], full[key], msg=lambda m: f"{key}: {m}")
        # the logging idiom works where forward's entries are scalars
        scalars = {k: v.item() for k, v in out.items() if v.numel() == 1}
        assert "loss_actor" in scalars

    def test_select_out_keys_returns_only_the_selection(self):
        loss = self.make_loss()
        loss.select_out_keys("loss_actor", self.critic_loss_key)
        out = seeded(loss, make_batch())
        assert set(out.keys()) == {"loss_actor", self.critic_loss_key}

    def test_keyword_call_equals_the_tensordict_call(self):
        loss = self.make_loss()
        td = make_batch()
        kwargs = {"_".join((key,) if isinstance(key, str) else key): td.get(key) for key in loss.in_keys}
        assert "next_done" in kwargs
        loss.select_out_keys("loss_actor", self.critic_loss_key)
        by_td = seeded(loss, td.clone())
        by_kwargs = seeded(loss, **kwargs)
        torch.testing.assert_close(by_kwargs[0], by_td["loss_actor"])
        torch.testing.assert_close(by_kwargs[1], by_td[self.critic_loss_key])

    # -- independence of the losses ------------------------------------------------------

    def test_critic_loss_trains_the_critics_only(self):
        loss = self.make_loss()
        td = make_batch()
        # an action that carries the actor's graph, as one fresh from the actor does
        actor_params = list(loss.actor_network_params.values(True, True))
        td.set("action", td["action"] + 0 * actor_params[0].sum())
        loss_critic, _ = seeded(loss.value_loss, td)
        loss_critic.backward()
        assert all(p.grad is None or not p.grad.any() for p in actor_params)
        assert any(p.grad is not None and p.grad.any() for p in loss.critic_params.values(True, True))

    def test_actor_loss_trains_the_actor_only(self):
        loss = self.make_loss()
        loss_actor, _ = seeded(loss.actor_loss, make_batch())
        loss_actor.backward()
        assert all(p.grad is None or not p.grad.any() for p in loss.critic_params.values(True, True))
        trainable = [p for p in loss.actor_network_params.values(True, True) if p.requires_grad]
        assert trainable and all(p.grad is not None and p.grad.any() for p in trainable)

    def test_gradients_reach_every_trainable_tensor_and_no_target(self):
        loss = self.make_loss()
        total_loss(seeded(loss, make_batch())).backward()
        names = [name for name, _ in loss.named_parameters()]
        for prefix in ("actor_network_params.", f"{loss.critic_name}_params."):
            assert any(n.startswith(prefix) for n in names), f"no trainable {prefix}"
        for name, param in loss.named_parameters():
            assert param.grad is not None, f"{name} got no gradient"
            assert param.grad.abs().sum() > 0, f"{name} got an all-zero gradient"
        for name, target in loss.named_buffers():
            if name.startswith("target_"):
                assert not target.requires_grad, name
                assert target.grad is None, name

    # -- priorities and weights ---------------------------------------------------------

    @pytest.mark.parametrize("entry", ["forward", "value_loss"])
    def test_td_error_written(self, entry):
        loss = self.make_loss()
        td = make_batch()
        assert "td_error" not in td.keys()
        seeded(loss if entry == "forward" else loss.value_loss, td)
        _, meta = seeded(loss.value_loss, make_batch())  # same seed: the same target
        obs, action, *_ = columns(td)
        pred = torch.stack([raw_critic(loss, obs, action, member=i) for i in range(loss.num_qvalue_nets)])
        expected = (pred - meta["target_value"].expand_as(pred)).abs().amax(0)
        assert td["td_error"].shape == td.batch_size
        assert not td["td_error"].requires_grad
        torch.testing.assert_close(td["td_error"], expected, atol=ATOL, rtol=1e-5)

    def test_the_batch_gains_the_priority_and_nothing_else(self):
        loss = self.make_loss()
        td = make_batch()
        keys, next_keys = set(td.keys(True, True)), set(td["next"].keys(True, True))
        before = td.clone()
        seeded(loss, td)
        assert set(td.keys(True, True)) == keys | {"td_error"}
        assert set(td["next"].keys(True, True)) == next_keys
        assert (td.exclude("td_error") == before).all()

    @pytest.mark.parametrize("method", ["value_loss", "actor_loss"])
    def test_priority_weight_is_a_weighted_mean_of_the_unreduced_loss(self, method):
        loss_none = self.make_loss(reduction="none")
        loss_mean = self.make_loss()
        loss_mean.load_state_dict(loss_none.state_dict())
        td = make_batch()
        per_sample, _ = seeded(getattr(loss_none, method), td.clone())
        assert per_sample.shape == td.batch_size
        weights = torch.linspace(0.1, 2.0, td.shape[0])
        td_w = td.clone().set("priority_weight", weights)
        weighted, _ = seeded(getattr(loss_mean, method), td_w)
        torch.testing.assert_close(weighted, (weights * per_sample).sum() / weights.sum(), atol=ATOL, rtol=1e-5)
        # and the weights do change the result
        unweighted, _ = seeded(getattr(loss_mean, method), td.clone())
        assert not torch.allclose(weighted, unweighted)

    def test_use_prioritized_weights_false_ignores_weights(self):
        loss = self.make_loss(use_prioritized_weights=False)
        td = make_batch()
        plain, _ = seeded(loss.value_loss, td.clone())
        td_w = td.clone().set("priority_weight", torch.linspace(0.1, 2.0, td.shape[0]))
        weighted, _ = seeded(loss.value_loss, td_w)
        torch.testing.assert_close(plain, weighted)

    # -- reductions ----------------------------------------------------------------------

    def test_reductions(self):
        losses = {r: self.make_loss(reduction=r) for r in ("none", "mean", "sum")}
        state = losses["none"].state_dict()
        for loss in losses.values():
            loss.load_state_dict(state)
        outs = {r: seeded(passes, loss, make_batch()) for r, loss in losses.items()}
        for key in ("loss_actor", self.critic_loss_key, *self.extra_loss_keys):
            none = outs["none"][key]
            assert none.shape == (make_batch().shape[0],), key
            torch.testing.assert_close(outs["mean"][key], none.mean(), atol=ATOL, rtol=1e-5)
            torch.testing.assert_close(outs["sum"][key], none.sum(), atol=ATOL, rtol=1e-5)

    # -- bootstrapping ------------------------------------------------------------------

    def test_truncation_bootstraps_and_termination_does_not(self):
        loss = self.make_loss()
        gamma = float(loss.value_estimator.gamma)
        n = 8
        terminated = torch.tensor([True, False] * (n // 2)).unsqueeze(-1)
        done = torch.ones(n, 1, dtype=torch.bool)  # every row done; the odd ones only truncated
        td = make_batch(n, terminated=terminated, done=done)
        _, meta = seeded(loss.value_loss, td)
        reward = td["next", "reward"].squeeze(-1)
        target, next_value = meta["target_value"], meta["next_state_value"]
        term = terminated.squeeze(-1)
        torch.testing.assert_close(target[..., term], reward[term].expand_as(target[..., term]))
        assert (next_value[..., ~term].abs() > 1e-6).all()
        torch.testing.assert_close(target[..., ~term], reward[~term] + gamma * next_value[..., ~term])

    def test_make_value_estimator_sets_gamma(self):
        loss = self.make_loss()
        loss.make_value_estimator(gamma=0.5)
        td = make_batch(terminated=torch.zeros(16, 1, dtype=torch.bool))
        _, meta = seeded(loss.value_loss, td)
        reward = td["next", "reward"].squeeze(-1)
        torch.testing.assert_close(meta["target_value"], reward + 0.5 * meta["next_state_value"])
        with pytest.raises(ValueError, match="gamma=1.5"):
            loss.make_value_estimator(gamma=1.5)

    def test_fused_td0_target_equals_torchrl_td0_estimator(self):
        loss = self.make_loss()
        loss.make_value_estimator(gamma=0.8)
        td = make_batch()
        _, meta = seeded(loss.value_loss, td)
        estimator = TD0Estimator(gamma=0.8, value_network=None)
        estimator.set_keys(value="next_value")
        next_value = meta["next_state_value"]
        expected = []
        for v in next_value.reshape(-1, td.shape[0]):  # SD3: one row per pair
            expected.append(estimator.value_estimate(td.clone().set(("next", "next_value"), v.unsqueeze(-1))).squeeze(-1))
        torch.testing.assert_close(meta["target_value"], torch.stack(expected).reshape(next_value.shape))

    @pytest.mark.parametrize("value_type", [ValueEstimators.TD0, ValueEstimators.TDLambda])
    def test_n_step_transitions_discount_by_gamma_to_the_n(self, value_type):
        """TorchRL's ``MultiStep`` writes ``steps_to_next_obs``: the bootstrap is discounted by ``gamma^n``."""
        loss = self.make_loss()
        hyper = {"gamma": 0.9} if value_type is ValueEstimators.TD0 else {"gamma": 0.9, "lmbda": 0.0}
        loss.make_value_estimator(value_type, **hyper)  # TD(lambda=0) is TD(0) by TorchRL's own code
        td = make_batch()
        steps = torch.tensor([1, 2, 3, 3] * (td.shape[0] // 4)).unsqueeze(-1)
        td.set("steps_to_next_obs", steps)
        _, meta = seeded(loss.value_loss, td)
        reward = td["next", "reward"].squeeze(-1)
        alive = (~td["next", "terminated"].squeeze(-1)).float()
        expected = reward + 0.9 ** steps.squeeze(-1).float() * alive * meta["next_state_value"]
        torch.testing.assert_close(meta["target_value"], expected, atol=ATOL, rtol=1e-5)

    @pytest.mark.parametrize("value_type", [ValueEstimators.TD1, ValueEstimators.TDLambda])
    def test_multi_step_estimators_match_a_hand_recursion(self, value_type):
        loss = self.make_loss()
        gamma, lmbda = 0.9, (1.0 if value_type is ValueEstimators.TD1 else 0.7)
        hyper = {"gamma": gamma} if value_type is ValueEstimators.TD1 else {"gamma": gamma, "lmbda": lmbda}
        loss.make_value_estimator(value_type, **hyper)
        td = make_batch()  # read as one trajectory: time is the batch dimension
        _, meta = seeded(loss.value_loss, td)
        v = meta["next_state_value"]
        reward = td["next", "reward"].squeeze(-1)
        term, done = td["next", "terminated"].squeeze(-1), td["next", "done"].squeeze(-1)
        expected = torch.zeros_like(v)
        steps = td.shape[0]
        for t in reversed(range(steps)):
            # the lambda-return: cut at every done and at the end of the batch
            cut = bool(done[t]) or t == steps - 1
            bootstrap = v[..., t] if cut else (1 - lmbda) * v[..., t] + lmbda * expected[..., t + 1]
            expected[..., t] = reward[t] + gamma * (~term[t]).float() * bootstrap
        torch.testing.assert_close(meta["target_value"], expected, atol=ATOL, rtol=1e-5)
        # and it differs from TD(0) on the steps that are not cut
        loss.make_value_estimator(gamma=gamma)
        _, meta0 = seeded(loss.value_loss, td)
        assert not torch.allclose(meta0["target_value"], meta["target_value"])

    # -- keys ----------------------------------------------------------------------------

    def test_set_keys_renames_every_key(self):
        loss = self.make_loss()
        renamed = self.make_loss(keys=RENAMED_KEYS)
        self.set_loss_keys(renamed, RENAMED_KEYS)
        # TorchRL's TanhModule names its bound buffers after the action key; nothing else differs
        result = renamed.load_state_dict(loss.state_dict(), strict=False)
        assert all(k.endswith(("_low", "_high")) for k in [*result.missing_keys, *result.unexpected_keys])
        td, td_renamed = make_batch(), make_batch(keys=RENAMED_KEYS)
        weights = torch.linspace(0.5, 1.5, td.shape[0])
        td.set("priority_weight", weights)
        td_renamed.set(RENAMED_KEYS["priority_weight"], weights)
        out = seeded(passes, loss, td)
        out_renamed = seeded(passes, renamed, td_renamed)
        for key in ("loss_actor", self.critic_loss_key, "target_value"):
            torch.testing.assert_close(out[key], out_renamed[key])
        assert RENAMED_KEYS["priority"] in td_renamed.keys()
        assert "td_error" not in td_renamed.keys()
        torch.testing.assert_close(td_renamed[RENAMED_KEYS["priority"]], td["td_error"])
        assert RENAMED_KEYS["reward"] in str(renamed.in_keys)

    def test_set_keys_rejects_unknown_key(self):
        with pytest.raises(ValueError, match="not an accepted tensordict key"):
            self.make_loss().set_keys(obsrvation="x")

    # -- targets ---------------------------------------------------------------------------

    @staticmethod
    def _targets(loss):
        return {n: b.clone() for n, b in loss.named_buffers() if n.startswith("target_")}

    def test_soft_update_moves_targets(self):
        loss = self.make_loss()
        updater = SoftUpdate(loss, tau=0.25)
        before = self._targets(loss)
        with torch.no_grad():
            for p in loss.parameters():
                p.add_(1.0)
        updater.step()
        after = self._targets(loss)
        moved = [n for n in before if not torch.allclose(before[n], after[n])]
        assert moved, "SoftUpdate moved no target"
        for name in moved:
            torch.testing.assert_close(after[name], before[name] + 0.25, atol=1e-5, rtol=0)

    def test_hard_update_copies_targets(self):
        loss = self.make_loss()
        updater = HardUpdate(loss, value_network_update_interval=2)
        with torch.no_grad():
            for p in loss.parameters():
                p.mul_(2.0).add_(1.0)
        before = self._targets(loss)
        updater.step()
        assert all(torch.equal(before[n], b) for n, b in self._targets(loss).items()), "moved before the interval"
        updater.step()
        sources = dict(loss.named_parameters())
        for name, target in self._targets(loss).items():
            source = sources.get(name.removeprefix("target_"))
            if source is not None:
                torch.testing.assert_close(target, source.detach())

    # -- state ---------------------------------------------------------------------------

    def test_state_dict_round_trip(self):
        loss = self.make_loss()
        with torch.no_grad():
            for p in loss.parameters():
                p.add_(0.1 * torch.randn_like(p))
        other = self.make_loss()
        other.load_state_dict(loss.state_dict())
        for (name, a), (_, b) in zip(loss.state_dict().items(), other.state_dict().items(), strict=True):
            torch.testing.assert_close(a, b, msg=lambda m: f"{name}: {m}")
        out, out_other = seeded(loss, make_batch()), seeded(other, make_batch())
        for key in ("loss_actor", self.critic_loss_key, *self.extra_loss_keys):
            torch.testing.assert_close(out[key], out_other[key])

    # -- bad input -----------------------------------------------------------------------

    @pytest.mark.parametrize(
        ("kwarg", "value"), [("loss_function", "huber"), ("reduction", "avg"), ("use_prioritized_weights", "yes")]
    )
    def test_bad_constructor_values_are_named(self, kwarg, value):
        with pytest.raises(ValueError, match=f"{kwarg}={value!r}"):
            self.make_loss(**{kwarg: value})

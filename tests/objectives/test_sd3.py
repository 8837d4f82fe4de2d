import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from cc_torchrl.objectives import SD3_BETA, PairSoftUpdate, SD3Loss, SD3Policy, sd3_beta
from tests.objectives.contract import LossContract, passes, seeded
from tests.objectives.helpers import (
    ACT_DIM,
    BATCH,
    DEFAULT_KEYS,
    HIGH,
    LOW,
    OBS_DIM,
    SPEC,
    clip,
    columns,
    critics,
    deterministic_actor,
    gaussian_density,
    generic_critics,
    generic_deterministic_actor,
    make_batch,
    raw_actor,
    raw_critic,
)


def make_sd3(keys=DEFAULT_KEYS, **kwargs):
    kwargs.setdefault("policy_noise", 0.4)
    kwargs.setdefault("beta", 0.5)
    kwargs.setdefault("num_samples", 20)
    actors = [deterministic_actor(keys, seed=0), deterministic_actor(keys, seed=1)]
    return SD3Loss(actors, critics(2, keys), action_spec=SPEC, **kwargs)


def reference_target(loss, td, seed, pairs=(0, 1)):
    """Softmax targets by explicit loops over pairs and candidates (the SD3 page's equations)."""
    obs, action, reward, term, next_obs = columns(td)
    gamma = float(loss.value_estimator.gamma)
    sigma, c, beta, k_samples = float(loss.policy_noise), float(loss.noise_clip), loss.beta, loss.num_samples
    torch.manual_seed(seed)
    eps = sigma * torch.randn(len(pairs), obs.shape[0], k_samples, ACT_DIM)
    targets, values = [], []
    for slot, i in enumerate(pairs):
        mu = raw_actor(loss, next_obs, target=True, member=i)
        qs = []
        for k in range(k_samples):
            candidate = clip(mu + clip(eps[slot, :, k], torch.tensor(-c), torch.tensor(c)), LOW, HIGH)
            q1 = raw_critic(loss, next_obs, candidate, member=0, target=True)
            q2 = raw_critic(loss, next_obs, candidate, member=1, target=True)
            qs.append(torch.minimum(q1, q2))
        q = torch.stack(qs, -1)  # [B, K]
        w = torch.exp(beta * (q - q.max(-1, keepdim=True).values))
        if loss.importance_sampling:
            w = w / gaussian_density(eps[slot], sigma)
        value = (w * q).sum(-1) / w.sum(-1)
        values.append(value)
        targets.append(reward + gamma * (1 - term) * value)
    return torch.stack(targets), torch.stack(values)


class TestSD3Loss(LossContract):
    extra_diagnostics = ("q_gap", "effective_samples", "state_action_value_actor")
    importance_sampling = False

    def make_loss(self, keys=DEFAULT_KEYS, **kwargs):
        kwargs.setdefault("importance_sampling", self.importance_sampling)
        return make_sd3(keys, **kwargs)

    def reference(self, loss, td, seed):
        obs, action, *_ = columns(td)
        target, value = reference_target(loss, td, seed)
        loss_q = sum(((raw_critic(loss, obs, action, member=i) - target[i]) ** 2).mean() for i in range(2))
        loss_actor = sum(
            -raw_critic(loss, obs, raw_actor(loss, obs, member=i), member=i).mean() for i in range(2)
        )
        return {"target_value": target, "next_state_value": value, "loss_qvalue": loss_q, "loss_actor": loss_actor}


class TestSD3LossImportanceSampling(TestSD3Loss):
    importance_sampling = True


class TestSD3LossGeneric(TestSD3Loss):
    """The whole contract again, through the generic (vmap) paths of modules that are not plain MLPs."""

    def make_loss(self, keys=DEFAULT_KEYS, **kwargs):
        kwargs.setdefault("policy_noise", 0.4)
        kwargs.setdefault("beta", 0.5)
        kwargs.setdefault("num_samples", 20)
        actors = [generic_deterministic_actor(keys, seed=0), generic_deterministic_actor(keys, seed=1)]
        loss = SD3Loss(actors, generic_critics(2, keys), action_spec=SPEC, **kwargs)
        assert not loss.critic_engine.fast and not loss.actor_engine.fast
        return loss


def test_defaults_follow_the_paper():
    loss = SD3Loss(deterministic_actor(), critics(1)[0], action_spec=SPEC)
    assert loss.num_samples == 50 and not loss.importance_sampling and loss.loss_function == "l2"
    assert float(loss.policy_noise) == pytest.approx(0.2) and float(loss.noise_clip) == pytest.approx(0.5)
    weight = loss.actor_network_params["module", "0", "module", "0", "weight"]
    assert weight.shape[0] == 2 and not torch.equal(weight[0], weight[1])


def test_zero_noise_gives_the_unsmoothed_td3_target():
    loss = make_sd3(policy_noise=0.0)
    td = make_batch()
    _, meta = seeded(loss.value_loss, td)
    _, _, _, _, next_obs = columns(td)
    for i in range(2):
        mu = raw_actor(loss, next_obs, target=True, member=i)
        expected = torch.minimum(*[raw_critic(loss, next_obs, mu, member=j, target=True) for j in range(2)])
        torch.testing.assert_close(meta["next_state_value"][i], expected, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("beta, reduce", [(0.0, "mean"), (1e7, "max")])
def test_beta_limits_give_mean_and_max_of_the_candidates(beta, reduce):
    loss = make_sd3(beta=beta)
    td = make_batch()
    _, meta = seeded(loss.value_loss, td, seed=5)
    # the candidates' values, from the reference loops with beta = 0 (plain weights)
    loss.beta = 0.0
    captured = {}
    original = torch.stack

    def spy(tensors, dim=0, **kw):
        out = original(tensors, dim, **kw)
        if dim == -1:
            captured.setdefault("q", []).append(out)
        return out

    torch.stack = spy
    try:
        reference_target(loss, td, seed=5)
    finally:
        torch.stack = original
    q = torch.stack(captured["q"])  # [2, B, K]
    expected = q.mean(-1) if reduce == "mean" else q.amax(-1)
    torch.testing.assert_close(meta["next_state_value"], expected, atol=1e-4, rtol=1e-5)


class _MatmulCounter(TorchDispatchMode):
    OPS = {"aten.baddbmm.default", "aten.bmm.default", "aten.addmm.default", "aten.mm.default"}

    def __init__(self):
        super().__init__()
        self.count = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.count += str(func) in self.OPS
        return func(*args, **(kwargs or {}))


@pytest.mark.parametrize("num_samples", [5, 50])
def test_one_batched_critic_call_scores_every_candidate(num_samples):
    loss = make_sd3(num_samples=num_samples)
    assert loss.critic_engine.fast, "the builders' critics take the batched-matmul path"
    with torch.no_grad(), _MatmulCounter() as counter:
        seeded(loss.value_loss, make_batch())
    layers = len(loss.critic_engine.plan)
    # target actors (both at once), the 2 x 2 x K target scores, Q_i(s, a): one matmul per
    # layer each, however many candidates and members, plus the state part of the scores'
    # first layer, computed once per state
    assert counter.count == 3 * layers + 1


@pytest.mark.parametrize("action_first", [False, True])
def test_the_state_part_once_per_state_is_the_whole_first_layer(action_first):
    """``W [s, a] + b = (W_s s + b) + W_a a``, wherever the action sits among the critic's inputs."""
    from torchrl.modules import MLP, ValueOperator

    torch.manual_seed(0)
    keys = ["action", "observation"] if action_first else ["observation", "action"]
    critic = ValueOperator(MLP(in_features=OBS_DIM + ACT_DIM, out_features=1, num_cells=[16, 16]), in_keys=keys)
    loss = SD3Loss(deterministic_actor(), critic, action_spec=SPEC, num_samples=7)
    engine = loss.critic_engine
    assert engine.fast
    td = make_batch()
    candidates = torch.randn(2, BATCH, 7, ACT_DIM)
    per_state = engine.q(td, loss.critic_params, action=candidates, leading=1)
    whole = engine._q_raw(engine._input(td, candidates, 1), loss.critic_params, paired=False)
    assert per_state.shape == (2, 2, BATCH, 7)
    torch.testing.assert_close(per_state, whole, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("rows_per_block", [1, 7, 300])
def test_candidates_scored_in_blocks_equal_one_pass(rows_per_block, monkeypatch):
    """Blocks of candidate rows (uneven ones included) give the scores of one pass over all of them."""
    from cc_torchrl.objectives.engine import CriticEnsemble

    loss = make_sd3(num_samples=9)
    engine = loss.critic_engine
    td = make_batch()
    candidates = torch.randn(2, BATCH, 9, ACT_DIM)
    monkeypatch.setattr(CriticEnsemble, "rows_per_block", None)
    whole = engine.q(td, loss.critic_params, action=candidates, leading=1)
    monkeypatch.setattr(CriticEnsemble, "rows_per_block", rows_per_block)
    blocked = engine.q(td, loss.critic_params, action=candidates, leading=1)
    assert blocked.shape == (2, 2, BATCH, 9)
    torch.testing.assert_close(blocked, whole, atol=1e-6, rtol=1e-6)


def test_generic_critic_scores_every_candidate_in_one_vmapped_call():
    loss = make_sd3(num_samples=50)
    loss.critic_engine.fast = False  # force the generic path, used for critics that are not plain MLPs
    calls = []
    handle = loss.critic.module.register_forward_hook(lambda m, i, o: calls.append(i[0].shape))
    try:
        seeded(loss.value_loss, make_batch())
    finally:
        handle.remove()
    # one call for the 2 x 2 x K target scores, one for Q_i(s, a): no loop over K or members
    assert len(calls) == 2
    assert calls[0][-2] == 50 and calls[0][-3] == BATCH


def test_shapes():
    loss = make_sd3()
    out = seeded(passes, loss, make_batch())
    assert out["target_value"].shape == (2, BATCH)
    assert out["next_state_value"].shape == (2, BATCH)
    assert 1.0 <= float(out["effective_samples"]) <= loss.num_samples


@pytest.mark.parametrize("pair", [0, 1])
def test_one_pair_at_a_time(pair):
    loss = make_sd3()
    td = make_batch()
    loss_q, meta = seeded(loss.value_loss, td.clone(), pair=pair)
    assert meta["target_value"].shape == (1, BATCH)
    target, _ = reference_target(loss, td, seed=0, pairs=(pair,))
    obs, action, *_ = columns(td)
    expected = ((raw_critic(loss, obs, action, member=pair) - target[0]) ** 2).mean()
    torch.testing.assert_close(loss_q, expected, atol=1e-5, rtol=1e-5)
    loss_actor, _ = loss.actor_loss(td, pair=pair)
    (loss_q + loss_actor).backward()
    for name, param in loss.named_parameters():
        assert param.grad[pair].abs().sum() > 0, name
        assert param.grad[1 - pair].abs().sum() == 0, f"{name}: the other pair got a gradient"
    with pytest.raises(ValueError, match="pair=2"):
        loss.value_loss(td, pair=2)


def test_pair_soft_update_moves_one_pair():
    loss = make_sd3()
    updater = PairSoftUpdate(loss, tau=0.5)
    with torch.no_grad():
        for p in loss.parameters():
            p.add_(1.0)
    before = loss.target_qvalue_network_params.clone()
    updater.step(pair=1)
    moved = loss.target_qvalue_network_params - before
    for _, delta in moved.items(True, True):
        assert delta[0].abs().max() == 0 and torch.allclose(delta[1], torch.full_like(delta[1], 0.5))
    updater.step()
    moved = loss.target_qvalue_network_params - before
    for _, delta in moved.items(True, True):
        assert (delta[0].abs() > 0.1).all()


def test_policy_acts_by_the_q_rule():
    loss = make_sd3()
    policy = SD3Policy(loss)
    td = make_batch(256)
    obs = td["observation"]
    a1, a2 = raw_actor(loss, obs, member=0), raw_actor(loss, obs, member=1)
    gap = raw_critic(loss, obs, a1, member=0) - raw_critic(loss, obs, a2, member=1)
    with torch.no_grad():  # centre critic 1 on critic 2 so that both branches are taken
        loss.critic_params["module", "4", "bias"][0] -= gap.median()
    q1, q2 = raw_critic(loss, obs, a1, member=0), raw_critic(loss, obs, a2, member=1)
    first = q1 >= q2
    acted = policy(td.select("observation"))["action"]
    assert first.any() and (~first).any(), "the fixture should exercise both branches"
    torch.testing.assert_close(acted, torch.where(first.unsqueeze(-1), a1, a2))
    # it follows the loss's live parameters
    with torch.no_grad():
        for p in loss.parameters():
            p.mul_(0.5)
    assert not torch.allclose(policy(td.select("observation"))["action"], acted)


def test_beta_table():
    assert SD3_BETA == {
        "Ant": 0.001,
        "HalfCheetah": 0.005,
        "Hopper": 0.05,
        "Walker2d": 0.1,
        "Humanoid": 0.05,
        "Swimmer": 500.0,
        "BipedalWalker": 0.05,
        "LunarLanderContinuous": 0.5,
    }
    assert sd3_beta("HalfCheetah-v5") == 0.005 and sd3_beta("Ant-v4") == 0.001
    assert sd3_beta("BipedalWalker-v3") == 0.05 and sd3_beta("Swimmer") == 500.0
    with pytest.raises(KeyError, match="Pendulum-v1"):
        sd3_beta("Pendulum-v1")


@pytest.mark.parametrize(
    "bad, field", [({"num_samples": 0}, "num_samples=0"), ({"beta": -1.0}, "beta=-1.0"), ({"noise_clip": -1}, "noise_clip")]
)
def test_bad_values_are_named(bad, field):
    with pytest.raises(ValueError, match=field):
        make_sd3(**bad)


def test_list_of_wrong_length_is_named():
    with pytest.raises(ValueError, match="actor_network: got a list of 3"):
        SD3Loss([deterministic_actor()] * 3, critics(2), action_spec=SPEC)

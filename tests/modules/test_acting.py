"""The lean acting modules give the actions of the TorchRL modules they replace, bit for bit.

``GaussianExploration`` against ``AdditiveGaussianModule``, ``TanhNormalSampler`` against the
tanh-normal ``ProbabilisticActor``: the same seed gives the same actions, in every exploration
mode, on their own and inside a collector; plus the bounds, the modes, the live parameters and
the constructor's errors.
"""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torchrl.data import Bounded
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import (
    MLP,
    AdditiveGaussianModule,
    IndependentNormal,
    OrnsteinUhlenbeckProcessModule,
    ProbabilisticActor,
    TanhNormal,
)

from cc_torchrl.modules import (
    GaussianExploration,
    TanhNormalSampler,
    make_deterministic_actor,
    make_qvalue,
    make_tanh_normal_actor,
)

RANDOM, DETERMINISTIC = ExplorationType.RANDOM, ExplorationType.DETERMINISTIC

#: (low, high) per dimension: HalfCheetah's, Pendulum's, a range that is not a power of two
#: (Humanoid's +-0.4), and mixed, asymmetric ranges
BOUNDS = {
    "halfcheetah": (-torch.ones(6), torch.ones(6)),
    "pendulum": (-2 * torch.ones(1), 2 * torch.ones(1)),
    "humanoid": (-0.4 * torch.ones(17), 0.4 * torch.ones(17)),
    "mixed": (torch.tensor([-0.4, -1.0, 0.0, -3.0]), torch.tensor([0.4, 1.0, 0.3, 5.0])),
}
BATCHES = [(), (1,), (5,), (3, 40)]


def torchrl_gaussian(low, high, sigma: float) -> AdditiveGaussianModule:
    """The noise ``noisy_policy`` built before: TorchRL's module, standard deviation sigma * half range."""
    spec = Bounded(low, high, low.shape)
    module = AdditiveGaussianModule(spec, sigma_init=sigma, sigma_end=sigma, std=1.0)
    module.std = ((high - low) / 2).clone()
    return module


def lean_gaussian(low, high, sigma: float) -> GaussianExploration:
    return GaussianExploration(low, high, torch.tensor(sigma), (high - low) / 2)


def actions(low, high, batch, seed=0):
    """Actions inside the bounds, some of them on a bound (the noise then pushes some outside)."""
    g = torch.Generator().manual_seed(seed)
    u = torch.rand(*batch, low.numel(), generator=g)
    a = low + (high - low) * u
    if a.numel() > 2:
        a.view(-1)[0], a.view(-1)[-1] = low.view(-1)[0], high.view(-1)[-1]
    return a


def act(module, td, mode, seed=None):
    if seed is not None:
        torch.manual_seed(seed)
    with torch.no_grad(), set_exploration_type(mode):
        return module(td.clone())


# -- GaussianExploration ----------------------------------------------------------------------


@pytest.mark.parametrize("sigma", [0.1, 0.3, 2.0])
@pytest.mark.parametrize("batch", BATCHES, ids=str)
@pytest.mark.parametrize("task", sorted(BOUNDS))
def test_gaussian_equals_additive_gaussian_module_bit_for_bit(task, batch, sigma):
    low, high = BOUNDS[task]
    theirs, ours = torchrl_gaussian(low, high, sigma), lean_gaussian(low, high, sigma)
    td = TensorDict({"action": actions(low, high, batch)}, list(batch))
    for seed in range(3):
        expected = act(theirs, td, RANDOM, seed)["action"]
        got = act(ours, td, RANDOM, seed)["action"]
        assert torch.equal(got, expected), (got - expected).abs().max()
        assert not torch.equal(got, td["action"])


def test_gaussian_leaves_the_global_generator_where_torchrl_leaves_it():
    low, high = BOUNDS["mixed"]
    td = TensorDict({"action": actions(low, high, (7,))}, [7])
    act(torchrl_gaussian(low, high, 0.2), td, RANDOM, seed=3)
    after_theirs = torch.rand(4)
    act(lean_gaussian(low, high, 0.2), td, RANDOM, seed=3)
    assert torch.equal(torch.rand(4), after_theirs)


@pytest.mark.parametrize("mode", [RANDOM, None])
def test_gaussian_adds_noise_under_random_and_no_exploration_type(mode):
    low, high = BOUNDS["halfcheetah"]
    noise = lean_gaussian(low, high, 0.1)
    td = TensorDict({"action": torch.zeros(4, 6)}, [4])
    torch.manual_seed(0)
    with torch.no_grad():
        if mode is None:
            out = noise(td.clone())["action"]
        else:
            with set_exploration_type(mode):
                out = noise(td.clone())["action"]
    assert (out != 0).all()
    torch.manual_seed(0)
    assert torch.equal(out, (torch.randn(4, 6) * 0.1).clamp(-1, 1))


@pytest.mark.parametrize("mode", [DETERMINISTIC, ExplorationType.MODE, ExplorationType.MEAN])
def test_gaussian_leaves_the_action_and_the_generator_alone_in_other_modes(mode):
    low, high = BOUNDS["mixed"]
    noise = lean_gaussian(low, high, 0.5)
    td = TensorDict({"action": actions(low, high, (3,))}, [3])
    state = torch.get_rng_state()
    out = act(noise, td, mode)
    assert torch.equal(out["action"], td["action"])
    assert torch.equal(torch.get_rng_state(), state)


def test_gaussian_clamps_to_the_bounds():
    low, high = BOUNDS["mixed"]
    noise = lean_gaussian(low, high, 50.0)
    td = TensorDict({"action": actions(low, high, (2000,))}, [2000])
    out = act(noise, td, RANDOM, seed=0)["action"]
    assert ((out >= low) & (out <= high)).all()
    assert (out == low).any(0).all() and (out == high).any(0).all(), "large noise hits both bounds"


def test_gaussian_noise_has_the_mean_and_standard_deviation_asked_for():
    low, high = torch.full((3,), -100.0), torch.full((3,), 100.0)  # bounds far away: no clamping
    sigma, scale = torch.tensor([0.1, 0.5, 1.0]), torch.tensor([1.0, 0.4, 3.0])
    noise = GaussianExploration(low, high, sigma, scale)
    base = torch.tensor([0.5, -2.0, 10.0])
    td = TensorDict({"action": base.expand(200_000, 3).clone()}, [200_000])
    offset = act(noise, td, RANDOM, seed=0)["action"] - base
    std = sigma * scale
    torch.testing.assert_close(noise.std, std)
    assert (offset.mean(0).abs() < 4 * std / 200_000**0.5).all()
    torch.testing.assert_close(offset.std(0), std, rtol=0.01, atol=0)


def test_gaussian_is_deterministic_under_a_seed_and_varies_without_it():
    low, high = BOUNDS["humanoid"]
    noise = lean_gaussian(low, high, 0.2)
    td = TensorDict({"action": torch.zeros(17)}, [])
    a, b = act(noise, td, RANDOM, seed=5)["action"], act(noise, td, RANDOM, seed=5)["action"]
    assert torch.equal(a, b)
    assert not torch.equal(a, act(noise, td, RANDOM)["action"])


def test_gaussian_buffers_follow_the_module():
    low, high = BOUNDS["pendulum"]
    noise = lean_gaussian(low, high, 0.1)
    assert {"low", "high", "sigma", "scale", "std"} <= set(dict(noise.named_buffers()))
    assert set(noise.state_dict()) == {"low", "high", "sigma", "scale", "std"}
    noise = noise.to(torch.float64)
    assert all(b.dtype == torch.float64 for b in noise.buffers())
    out = act(noise, TensorDict({"action": torch.zeros(1, dtype=torch.float64)}, []), RANDOM, seed=0)
    assert out["action"].dtype == torch.float64
    if torch.cuda.is_available():
        noise = noise.to("cuda")
        assert all(b.device.type == "cuda" for b in noise.buffers())
        out = act(noise, TensorDict({"action": torch.zeros(1, dtype=torch.float64, device="cuda")}, []), RANDOM)
        assert out["action"].device.type == "cuda"


def test_gaussian_keys_and_sigma_forms():
    noise = GaussianExploration(-torch.ones(2), torch.ones(2), 0.2, action_key=("agent", "act"))
    assert noise.in_keys == noise.out_keys == [("agent", "act")]
    td = TensorDict({"agent": {"act": torch.zeros(2)}}, [])
    out = act(noise, td, RANDOM, seed=0)
    torch.manual_seed(0)
    assert torch.equal(out["agent", "act"], torch.randn(2) * 0.2)
    per_dim = GaussianExploration(-torch.ones(2), torch.ones(2), [0.0, 0.3])
    out = act(per_dim, TensorDict({"action": torch.zeros(5, 2)}, [5]), RANDOM, seed=0)["action"]
    assert (out[:, 0] == 0).all() and (out[:, 1] != 0).all()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"sigma": -0.1}, r"sigma=-0\.1\d* is not supported; expected values finite and >= 0"),
        ({"sigma": float("nan")}, r"sigma=nan is not supported"),
        ({"sigma": torch.ones(3)}, r"sigma has shape \(3,\); expected a number or a shape that broadcasts"),
        ({"scale": torch.tensor([1.0, 0.0])}, r"scale=\[1\.0, 0\.0\] is not supported; expected values finite and > 0"),
        ({"low": torch.tensor([-1.0, 1.0])}, r"low=\[-1\.0, 1\.0\] is not below high=\[1\.0, 1\.0\]"),
        ({"low": torch.tensor([2.0, 2.0])}, r"expected low < high"),
        ({"low": -torch.ones(3)}, r"high has shape \(2,\) and low \(3,\); expected one shape"),
        ({"low": torch.tensor(-1.0), "high": torch.tensor(1.0)}, r"low=-1\.0 is not supported; expected one bound"),
        ({"high": torch.tensor([1.0, float("nan")])}, r"hold NaN"),
        ({"sigma": "x"}, r"sigma='x' is not supported; expected a number or a tensor"),
    ],
)
def test_gaussian_rejects_bad_arguments_by_name(kwargs, match):
    args = {"low": -torch.ones(2), "high": torch.ones(2), "sigma": 0.1, "scale": None, **kwargs}
    with pytest.raises(ValueError, match=match):
        GaussianExploration(**args)


def test_gaussian_accepts_infinite_bounds():
    noise = GaussianExploration(torch.tensor([-float("inf")]), torch.tensor([float("inf")]), 1.0)
    out = act(noise, TensorDict({"action": torch.full((1000, 1), 1e6)}, [1000]), RANDOM, seed=0)["action"]
    assert (out - 1e6).abs().max() > 1


# -- TanhNormalSampler ------------------------------------------------------------------------


def sac_actor(low, high, obs_dim=5, seed=0):
    torch.manual_seed(seed)
    return make_tanh_normal_actor(obs_dim, Bounded(low, high, low.shape), hidden_sizes=(16, 16))


def observations(batch, obs_dim=5, seed=1, spread=1.0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict({"observation": spread * torch.randn(*batch, obs_dim, generator=g)}, list(batch))


@pytest.mark.parametrize("spread", [1.0, 300.0], ids=["moderate", "saturated"])
@pytest.mark.parametrize("mode", [RANDOM, DETERMINISTIC, None], ids=str)
@pytest.mark.parametrize("batch", BATCHES, ids=str)
@pytest.mark.parametrize("task", ["halfcheetah", "mixed"])
def test_sampler_equals_the_probabilistic_actor_bit_for_bit(task, batch, mode, spread):
    low, high = BOUNDS[task]
    actor = sac_actor(low, high)
    sampler = TanhNormalSampler.from_actor(actor)
    td = observations(batch, spread=spread)
    for seed in range(3):
        expected = act(actor, td, mode, seed)
        got = act(sampler, td, mode, seed)
        for key in ("loc", "scale", "action"):
            assert torch.equal(got[key], expected[key]), (key, (got[key] - expected[key]).abs().max())
    # the generator is left where the actor leaves it
    act(actor, td, mode, 4)
    after_actor = torch.rand(3)
    act(sampler, td, mode, 4)
    assert torch.equal(torch.rand(3), after_actor)


def test_sampler_random_actions_vary_and_deterministic_ones_are_the_tanh_of_loc():
    low, high = BOUNDS["mixed"]
    sampler = TanhNormalSampler.from_actor(sac_actor(low, high))
    td = observations((1000,))
    det = act(sampler, td, DETERMINISTIC)
    mid, half = (high + low) / 2, (high - low) / 2
    torch.testing.assert_close(det["action"], mid + half * det["loc"].tanh())
    a, b = act(sampler, td, RANDOM, 0)["action"], act(sampler, td, RANDOM, 0)["action"]
    assert torch.equal(a, b)
    c = act(sampler, td, RANDOM, 1)["action"]
    assert not torch.equal(a, c)
    # the draw is loc + scale * eps: recover eps, it is standard normal
    pre = torch.atanh(((a - mid) / half).clamp(-1 + 1e-6, 1 - 1e-6))
    eps = (pre - det["loc"]) / det["scale"]
    assert abs(float(eps.mean())) < 0.05 and abs(float(eps.std()) - 1) < 0.05


@pytest.mark.parametrize("mode", [ExplorationType.MODE, ExplorationType.MEAN])
def test_sampler_acts_deterministically_where_tanh_normal_has_no_closed_form(mode):
    low, high = BOUNDS["halfcheetah"]
    actor = sac_actor(low, high)
    sampler = TanhNormalSampler.from_actor(actor)
    td = observations((4,))
    state = torch.get_rng_state()
    got = act(sampler, td, mode)["action"]
    assert torch.equal(torch.get_rng_state(), state)
    assert torch.equal(got, act(actor, td, DETERMINISTIC)["action"])


@pytest.mark.parametrize("task", ["halfcheetah", "mixed"])
def test_sampler_stays_inside_the_bounds(task):
    low, high = BOUNDS[task]
    sampler = TanhNormalSampler.from_actor(sac_actor(low, high))
    td = observations((500,), spread=1000.0)  # saturates the tanh
    for mode in (RANDOM, DETERMINISTIC):
        out = act(sampler, td, mode, 0)["action"]
        assert ((out >= low) & (out <= high)).all()
        if task == "halfcheetah":
            assert out.abs().max() == 1 - torch.finfo(torch.float32).resolution, "the safe tanh's clamp"


def test_sampler_reads_the_live_parameters_of_the_loss():
    from cc_torchrl.algorithms import SAC
    from cc_torchrl.objectives import SACLoss

    low, high = BOUNDS["mixed"]
    spec = Bounded(low, high, low.shape)
    actor = sac_actor(low, high)
    loss = SACLoss(actor, make_qvalue(5, 4, hidden_sizes=(16,)), action_spec=spec)
    sampler = SAC.acting_policy(loss, {}, None)
    assert isinstance(sampler, TanhNormalSampler) and sampler.head is loss.actor_network.module[0]
    td = observations((8,))
    before = act(sampler, td, DETERMINISTIC)["action"]
    assert torch.equal(before, act(loss.actor_network, td, DETERMINISTIC)["action"])
    # a training step moves the loss's parameters in place
    optim = torch.optim.SGD(list(loss.actor_network_params.values(True, True)), lr=0.5)
    for p in loss.actor_network_params.values(True, True):
        p.grad = torch.ones_like(p)
    optim.step()
    after = act(sampler, td, DETERMINISTIC)["action"]
    assert not torch.equal(after, before)
    assert torch.equal(after, act(loss.actor_network, td, DETERMINISTIC)["action"])
    # and the collector syncs the head's weights: the sampler's parameters are the actor's
    assert {id(p) for p in sampler.parameters()} == {id(p) for p in loss.actor_network.parameters()}


def test_sampler_moves_with_to_and_keeps_its_keys():
    low, high = BOUNDS["mixed"]
    sampler = TanhNormalSampler.from_actor(sac_actor(low, high))
    assert sampler.in_keys == ["observation"] and sampler.out_keys == ["loc", "scale", "action"]
    assert {"low", "high", "mid", "half_width"} <= set(dict(sampler.named_buffers()))
    sampler = sampler.to(torch.float64)
    td = observations((3,)).to(torch.float64)
    out = act(sampler, td, RANDOM, 0)["action"]
    assert out.dtype == torch.float64 and ((out >= low.double()) & (out <= high.double())).all()


def _normal_actor():
    body = TensorDictModule(nn_sequential(), in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(body, in_keys=["loc", "scale"], distribution_class=IndependentNormal)


def nn_sequential():
    return torch.nn.Sequential(MLP(in_features=5, out_features=4, num_cells=[8]), NormalParamExtractor())


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: make_deterministic_actor(5, Bounded(-torch.ones(2), torch.ones(2), (2,))),
         r"from_actor: actor=TensorDictSequential is not supported; expected a probabilistic actor"),
        (_normal_actor, r"distribution_class=IndependentNormal is not supported; expected torchrl.modules.TanhNormal"),
        (lambda: ProbabilisticActor(TensorDictModule(nn_sequential(), ["observation"], ["loc", "scale"]),
                                    in_keys=["loc", "scale"], distribution_class=TanhNormal,
                                    distribution_kwargs={"low": -torch.ones(2), "high": torch.ones(2),
                                                         "tanh_loc": True}),
         r"distribution_kwargs=.* are not supported; expected only low, high and the defaults"),
        (lambda: ProbabilisticActor(TensorDictModule(nn_sequential(), ["observation"], ["loc", "scale"]),
                                    in_keys=["loc", "scale"], distribution_class=TanhNormal),
         r"bounds low=-1.0, high=1.0 are numbers; expected one bound per action dimension"),
    ],
)
def test_from_actor_rejects_other_actors_by_name(make, match):
    with pytest.raises(ValueError, match=match):
        TanhNormalSampler.from_actor(make())


def test_sampler_rejects_bad_arguments_by_name():
    head = TensorDictModule(nn_sequential(), ["observation"], ["loc", "scale"])
    with pytest.raises(ValueError, match=r"low=\[1\.0, -1\.0\] is not below high=\[1\.0, 1\.0\]"):
        TanhNormalSampler(head, torch.tensor([1.0, -1.0]), torch.ones(2))
    with pytest.raises(ValueError, match=r"are not all finite; expected finite bounds"):
        TanhNormalSampler(head, torch.tensor([-float("inf"), -1.0]), torch.ones(2))
    with pytest.raises(ValueError, match=r"high has shape \(3,\) and low \(2,\)"):
        TanhNormalSampler(head, -torch.ones(2), torch.ones(3))
    with pytest.raises(ValueError, match=r"head writes \['loc', 'scale'\], not \['mu'\]; expected its out_keys"):
        TanhNormalSampler(head, -torch.ones(2), torch.ones(2), loc_key="mu")
    with pytest.raises(ValueError, match=r"head=Sequential is not supported; expected a tensordict module"):
        TanhNormalSampler(nn_sequential(), -torch.ones(2), torch.ones(2))
    with pytest.raises(ValueError, match=r"default_interaction_type='often' is not supported"):
        TanhNormalSampler(head, -torch.ones(2), torch.ones(2), default_interaction_type="often")


# -- the acting policies of the pipeline ------------------------------------------------------


def _pendulum():
    from cc_torchrl.envs import make_env

    return make_env("Pendulum-v1", seed=0)


def _collect(env, policy, seed: int, frames: int = 120) -> TensorDict:
    from torchrl.collectors import Collector

    torch.manual_seed(seed)
    env.set_seed(seed)
    collector = Collector(env, policy, frames_per_batch=frames, total_frames=frames)
    try:
        return next(iter(collector))
    finally:
        collector.shutdown()


def test_noisy_policy_gaussian_collects_what_the_torchrl_module_collected():
    from cc_torchrl.algorithms.spec import noisy_policy
    from cc_torchrl.envs import action_scale

    env = _pendulum()
    actor = make_deterministic_actor(3, env.action_spec, hidden_sizes=(16,))
    cfg = {"exploration": "gaussian", "exploration_noise": 0.3}
    policy = noisy_policy(actor, cfg, env)
    assert isinstance(policy[-1], GaussianExploration)
    torch.testing.assert_close(policy[-1].std, 0.3 * action_scale(env))
    old = TensorDictSequential(actor, torchrl_gaussian(env.action_spec.space.low, env.action_spec.space.high, 0.3))
    ours, theirs = _collect(_pendulum(), policy, 3), _collect(_pendulum(), old, 3)
    assert torch.equal(ours["action"], theirs["action"])
    assert torch.equal(ours["next", "observation"], theirs["next", "observation"])
    assert not torch.equal(ours["action"], act(actor, ours.select("observation"), DETERMINISTIC)["action"])


def test_noisy_policy_keeps_torchrl_ou_noise():
    from cc_torchrl.algorithms.spec import noisy_policy

    env = _pendulum()
    actor = make_deterministic_actor(3, env.action_spec, hidden_sizes=(16,))
    policy = noisy_policy(actor, {"exploration": "ou", "ou_theta": 0.15, "ou_sigma": 0.2}, env)
    assert isinstance(policy[-1], OrnsteinUhlenbeckProcessModule)


def test_sac_acting_policy_collects_what_the_probabilistic_actor_collected():
    from cc_torchrl.algorithms import SAC

    env = _pendulum()
    actor = make_tanh_normal_actor(3, env.action_spec, hidden_sizes=(16,))
    loss = SAC.loss_class(actor, make_qvalue(3, 1, hidden_sizes=(16,)), action_spec=env.action_spec)
    policy = SAC.acting_policy(loss, {}, env)
    assert isinstance(policy, TanhNormalSampler)
    ours, theirs = _collect(_pendulum(), policy, 4), _collect(_pendulum(), loss.actor_network, 4)
    for key in ("action", "loc", "scale", ("next", "observation")):
        assert torch.equal(ours[key], theirs[key]), key


@pytest.mark.parametrize("name", ["td3", "sac", "sd3", "ddpg"])
def test_evaluation_acts_as_before(name):
    from cc_torchrl.trainers.builders import build_loss, build_policy
    from cc_torchrl.trainers.evaluation import evaluate
    from tests.conftest import compose_config, tiny

    cfg = compose_config(tiny(loss=name))
    env = _pendulum()
    torch.manual_seed(0)
    loss = build_loss(cfg.loss, cfg.network, env, env_name="Pendulum-v1")
    policy = build_policy(loss, cfg.loss, env)
    before = {"sac": loss.actor_network, "td3": loss.actor_network, "ddpg": loss.actor_network}.get(name)
    if name == "sd3":
        from cc_torchrl.objectives import SD3Policy

        before = SD3Policy(loss)
    td = env.reset()
    with torch.no_grad(), set_exploration_type(DETERMINISTIC):
        assert torch.equal(policy(td.clone())["action"], before(td.clone())["action"])
    returns = evaluate(_pendulum(), policy, episodes=1, max_steps=30)
    assert returns == evaluate(_pendulum(), before, episodes=1, max_steps=30)


def test_both_modules_pickle_for_the_collector_workers():
    import pickle

    low, high = BOUNDS["mixed"]
    sampler = TanhNormalSampler.from_actor(sac_actor(low, high))
    noise = lean_gaussian(low, high, 0.3)
    td = observations((4,))
    for module, inputs in ((sampler, td), (noise, TensorDict({"action": actions(low, high, (4,))}, [4]))):
        copy = pickle.loads(pickle.dumps(module))
        assert torch.equal(act(copy, inputs, RANDOM, 2)["action"], act(module, inputs, RANDOM, 2)["action"])

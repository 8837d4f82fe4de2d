"""The lean acting modules give the actions of the TorchRL modules they replace, bit for bit.

``GaussianExploration`` against ``AdditiveGaussianModule``, ``TanhNormalSampler`` against the
tanh-normal ``ProbabilisticActor``, ``OrnsteinUhlenbeckExploration`` against
``OrnsteinUhlenbeckProcessModule``: the same seed gives the same actions, in every exploration
mode, on their own and inside a collector (OU's also on three copies, with resets); plus the
bounds, the modes, the live parameters, OU's state and resets, and the constructor's errors.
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
    OrnsteinUhlenbeckExploration,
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


@pytest.mark.parametrize(
    "options, taken",
    [({}, True), ({"event_dims": 1}, True), ({"upscale": 3.0}, True), ({"tanh_loc": False, "safe_tanh": True}, True),
     ({"event_dims": 2}, False), ({"tanh_loc": True}, False), ({"safe_tanh": False}, False), ({"min": -1.0}, False)],
)
def test_from_actor_takes_the_tanh_normals_the_sac_loss_draws_itself(options, taken):
    """One parser of a TanhNormal's options: the sampler takes exactly those the SAC loss's raw-tensor draw takes."""
    from cc_torchrl.objectives.engine import StochasticActor

    actor = ProbabilisticActor(TensorDictModule(nn_sequential(), ["observation"], ["loc", "scale"]),
                               in_keys=["loc", "scale"], distribution_class=TanhNormal,
                               distribution_kwargs={"low": -torch.ones(2), "high": 2 * torch.ones(2), **options})
    assert StochasticActor(actor, action_key="action", device="cpu", dtype=torch.float32).tanh_normal is taken
    if taken:
        sampler = TanhNormalSampler.from_actor(actor)
        assert torch.equal(sampler.high, 2 * torch.ones(2))
    else:
        with pytest.raises(ValueError, match=r"from_actor: the actor's distribution_kwargs=.* are not supported; "
                                             r"expected only low, high and the defaults"):
            TanhNormalSampler.from_actor(actor)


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


def test_noisy_policy_ou_is_the_lean_module_with_the_configured_process():
    from cc_torchrl.algorithms.spec import noisy_policy

    env = _pendulum()
    actor = make_deterministic_actor(3, env.action_spec, hidden_sizes=(16,))
    policy = noisy_policy(actor, {"exploration": "ou", "ou_theta": 0.3, "ou_sigma": 0.2}, env)
    noise = policy[-1]
    assert isinstance(noise, OrnsteinUhlenbeckExploration)
    # sigma in action units (Pendulum's scale is 2), theta as given, TorchRL's dt, mu = 0
    assert noise.sigma.item() == torch.tensor(0.4).item() and noise.theta.item() == torch.tensor(0.3).item()
    assert noise.dt.item() == torch.tensor(0.01).item() and noise.mu.item() == 0
    assert torch.equal(noise.low, env.action_spec.space.low) and torch.equal(noise.high, env.action_spec.space.high)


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


# -- OrnsteinUhlenbeckExploration -------------------------------------------------------------

OU_STATE = ("action", "_ou_prev_noise", "_ou_steps")


def torchrl_ou(low, high, theta: float, sigma: float) -> OrnsteinUhlenbeckProcessModule:
    """The OU noise ``noisy_policy`` built before: TorchRL's module, no annealing."""
    return OrnsteinUhlenbeckProcessModule(Bounded(low, high, low.shape), theta=theta, sigma=sigma,
                                          eps_init=1.0, eps_end=1.0)


def ou_steps(module, low, high, batch, steps: int, *, reset_rate=0.1, flag_shape=None, seed=0, mode=RANDOM):
    """Run ``module`` for ``steps`` calls on one tensordict that carries its state, as a collector
    does: a new in-bounds action each step, ``is_init`` True at the first step and then at random
    (per batch element); the per-step outputs (cloned) are returned."""
    g = torch.Generator().manual_seed(seed)
    flag_shape = (*batch, 1) if flag_shape is None else flag_shape
    td = TensorDict({}, list(batch))
    out = []
    for step in range(steps):
        td["action"] = actions(low, high, batch, seed=seed * 1000 + step)
        if reset_rate is not None:
            td["is_init"] = torch.rand(flag_shape, generator=g) < reset_rate if step else torch.ones(flag_shape,
                                                                                                       dtype=torch.bool)
        td = act(module, td, mode, seed=seed * 1000 + step)
        out.append(td.clone())
    return out


@pytest.mark.parametrize("theta, sigma", [(0.15, 0.2), (0.9, 0.37), (0.0, 3.0)])
@pytest.mark.parametrize("batch", BATCHES, ids=str)
@pytest.mark.parametrize("task", sorted(BOUNDS))
def test_ou_equals_torchrl_module_bit_for_bit(task, batch, theta, sigma):
    low, high = BOUNDS[task]
    theirs = ou_steps(torchrl_ou(low, high, theta, sigma), low, high, batch, 40)
    ours = ou_steps(OrnsteinUhlenbeckExploration(low, high, theta=theta, sigma=sigma), low, high, batch, 40)
    for step, (got, expected) in enumerate(zip(ours, theirs, strict=True)):
        for key in OU_STATE:
            assert got[key].dtype == expected[key].dtype and got[key].shape == expected[key].shape, (step, key)
            assert torch.equal(got[key], expected[key]), (step, key, (got[key] - expected[key]).abs().max())
    # the process ran: the state was carried (steps beyond 1) and reset (steps back to 1)
    counts = torch.stack([td["_ou_steps"] for td in ours])
    assert counts.max() > 3 and (counts[1:] == 1).any()
    assert not torch.equal(ours[-1]["action"], actions(low, high, batch, seed=39))


@pytest.mark.parametrize("batch, flag_shape", [((), (1,)), ((), ()), ((4,), (4,)), ((4,), (4, 3)), ((2, 3), (2, 3))],
                         ids=str)
def test_ou_brings_is_init_to_the_batch_shape_as_torchrl_does(batch, flag_shape):
    low, high = BOUNDS["mixed"]
    theirs = ou_steps(torchrl_ou(low, high, 0.5, 0.4), low, high, batch, 25, reset_rate=0.3, flag_shape=flag_shape)
    ours = ou_steps(OrnsteinUhlenbeckExploration(low, high, theta=0.5, sigma=0.4), low, high, batch, 25,
                    reset_rate=0.3, flag_shape=flag_shape)
    for got, expected in zip(ours, theirs, strict=True):
        for key in OU_STATE:
            assert torch.equal(got[key], expected[key]), key


def test_ou_without_is_init_never_resets_warns_once_and_equals_torchrl():
    low, high = BOUNDS["halfcheetah"]
    with pytest.warns(UserWarning, match="is_init"):
        theirs = ou_steps(torchrl_ou(low, high, 0.15, 0.2), low, high, (3,), 20, reset_rate=None)
    ours_module = OrnsteinUhlenbeckExploration(low, high, theta=0.15, sigma=0.2)
    with pytest.warns(UserWarning, match="no 'is_init' entry") as record:
        ours = ou_steps(ours_module, low, high, (3,), 20, reset_rate=None)
    assert len([w for w in record if "is_init" in str(w.message)]) == 1
    for got, expected in zip(ours, theirs, strict=True):
        for key in OU_STATE:
            assert torch.equal(got[key], expected[key]), key
    assert (ours[-1]["_ou_steps"] == 20).all()


def test_ou_follows_the_recursion_by_hand_and_restarts_each_copy_on_its_own():
    f64 = torch.float64
    low, high = torch.full((3,), -1e3, dtype=f64), torch.full((3,), 1e3, dtype=f64)  # far away: no clamping
    theta, sigma = torch.tensor([0.15, 1.0, 5.0], dtype=f64), torch.tensor([0.2, 0.05, 1.0], dtype=f64)
    mu, dt = 0.5, 0.05
    ou = OrnsteinUhlenbeckExploration(low, high, theta=theta, sigma=sigma, mu=mu, dt=dt)
    td = TensorDict({"action": torch.zeros(4, 3, dtype=torch.float64)}, [4])
    expected = torch.zeros(4, 3, dtype=torch.float64)
    for step in range(30):
        init = torch.tensor([step == 0, step % 7 == 0, step == 0, step % 3 == 0]).unsqueeze(-1)
        td["action"], td["is_init"] = torch.full((4, 3), 10.0, dtype=torch.float64), init
        td = act(ou, td, RANDOM, seed=step)
        torch.manual_seed(step)
        expected = torch.where(init, 0.0, expected)
        expected = expected + theta * (mu - expected) * dt + sigma * dt**0.5 * torch.randn(4, 3, dtype=f64)
        torch.testing.assert_close(td["_ou_prev_noise"], expected, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(td["action"], 10.0 + expected, rtol=1e-12, atol=1e-12)
    assert td["_ou_steps"].tolist() == [30, 2, 30, 3]


def test_ou_leaves_the_global_generator_where_torchrl_leaves_it():
    low, high = BOUNDS["mixed"]
    for module in (torchrl_ou(low, high, 0.15, 0.3), OrnsteinUhlenbeckExploration(low, high, sigma=0.3)):
        ou_steps(module, low, high, (5,), 3)
        if isinstance(module, OrnsteinUhlenbeckProcessModule):
            after_theirs = torch.rand(4)
    assert torch.equal(torch.rand(4), after_theirs)


@pytest.mark.parametrize("mode", [RANDOM, None])
def test_ou_acts_under_random_and_no_exploration_type(mode):
    low, high = BOUNDS["halfcheetah"]
    ou = OrnsteinUhlenbeckExploration(low, high, sigma=0.2)
    td = TensorDict({"action": torch.zeros(4, 6), "is_init": torch.ones(4, 1, dtype=torch.bool)}, [4])
    torch.manual_seed(0)
    with torch.no_grad():
        if mode is None:
            out = ou(td.clone())
        else:
            with set_exploration_type(mode):
                out = ou(td.clone())
    torch.manual_seed(0)
    first = torch.randn(4, 6) * (torch.tensor(0.2) * 0.1)  # from zero, one step: sigma * sqrt(dt) * eps
    assert torch.equal(out["action"], first) and torch.equal(out["_ou_prev_noise"], first)
    assert out["_ou_steps"].tolist() == [1, 1, 1, 1]


@pytest.mark.parametrize("mode", [DETERMINISTIC, ExplorationType.MODE, ExplorationType.MEAN])
def test_ou_leaves_the_action_the_state_and_the_generator_alone_in_other_modes(mode):
    low, high = BOUNDS["mixed"]
    ou = OrnsteinUhlenbeckExploration(low, high, sigma=0.5)
    td = ou_steps(ou, low, high, (3,), 4)[-1]
    state = torch.get_rng_state()
    out = act(ou, td, mode)
    assert torch.equal(torch.get_rng_state(), state)
    for key in OU_STATE:
        assert torch.equal(out[key], td[key]), key
    fresh = TensorDict({"action": actions(low, high, (3,))}, [3])
    assert set(act(ou, fresh, mode).keys()) == {"action"}


def test_ou_clamps_the_action_to_the_bounds_and_keeps_the_noise_unclamped():
    low, high = BOUNDS["mixed"]
    ou = OrnsteinUhlenbeckExploration(low, high, theta=0.0, sigma=200.0)
    steps = ou_steps(ou, low, high, (2000,), 3, reset_rate=0.0)
    out = steps[-1]
    assert ((out["action"] >= low) & (out["action"] <= high)).all()
    assert (out["action"] == low).any(0).all() and (out["action"] == high).any(0).all(), "large noise hits both bounds"
    assert out["_ou_prev_noise"].abs().max() > 10 * (high - low).max(), "the state is the process, not the clamp"


def test_ou_is_autocorrelated_and_has_the_stationary_spread_of_the_process():
    theta, sigma, dt = 2.0, 0.5, 0.05
    ou = OrnsteinUhlenbeckExploration(torch.full((1,), -1e3), torch.full((1,), 1e3), theta=theta, sigma=sigma, dt=dt)
    td = TensorDict({"action": torch.zeros(20_000, 1), "is_init": torch.zeros(20_000, 1, dtype=torch.bool)}, [20_000])
    noise = []
    torch.manual_seed(0)
    with torch.no_grad(), set_exploration_type(RANDOM):
        for _ in range(200):
            td["action"] = torch.zeros(20_000, 1)
            noise.append(ou(td)["_ou_prev_noise"].clone())
    a, b = noise[-2].squeeze(-1), noise[-1].squeeze(-1)
    keep = 1 - theta * dt
    stationary_std = sigma * (dt / (1 - keep**2)) ** 0.5
    assert abs(float(b.std()) - stationary_std) < 0.02 * stationary_std
    assert abs(float(torch.corrcoef(torch.stack([a, b]))[0, 1]) - keep) < 0.01


def test_ou_buffers_follow_the_module():
    low, high = BOUNDS["pendulum"]
    ou = OrnsteinUhlenbeckExploration(low, high, theta=0.15, sigma=0.4)
    assert set(ou.state_dict()) == {"low", "high", "theta", "sigma", "mu", "dt", "diffusion"}
    assert ou.diffusion.item() == (torch.tensor(0.4) * 0.1).item()
    ou = ou.to(torch.float64)
    assert all(b.dtype == torch.float64 for b in ou.buffers())
    out = ou_steps(ou, low.double(), high.double(), (2,), 2)[-1]
    assert out["action"].dtype == out["_ou_prev_noise"].dtype == torch.float64 and out["_ou_steps"].dtype == torch.int64
    if torch.cuda.is_available():
        ou = ou.to("cuda")
        td = TensorDict({"action": torch.zeros(2, 1, dtype=torch.float64, device="cuda"),
                         "is_init": torch.ones(2, 1, dtype=torch.bool, device="cuda")}, [2], device="cuda")
        out = act(ou, td, RANDOM)
        assert out["action"].device.type == out["_ou_prev_noise"].device.type == out["_ou_steps"].device.type == "cuda"


def test_ou_keys_and_nested_actions():
    ou = OrnsteinUhlenbeckExploration(-torch.ones(2), torch.ones(2), sigma=0.2, action_key=("agent", "act"),
                                      is_init_key=("agent", "start"), noise_key="n", steps_key=("agent", "k"))
    assert ou.in_keys == [("agent", "act")] and ou.out_keys == [("agent", "act"), "n", ("agent", "k")]
    td = TensorDict({"agent": TensorDict({"act": torch.zeros(5, 2), "start": torch.ones(5, 1, dtype=torch.bool)},
                                         [5])}, [])
    out = act(ou, td, RANDOM, seed=0)
    assert out["agent", "k"].shape == (5,) and (out["agent", "k"] == 1).all()  # the action's own batch
    torch.manual_seed(0)
    assert torch.equal(out["n"], torch.randn(5, 2) * (torch.tensor(0.2) * 0.1))
    assert torch.equal(out["agent", "act"], out["n"])


@pytest.mark.parametrize("flag_shape, reduced", [((3, 5), (3,)), ((5,), (5,))])
def test_ou_rejects_an_is_init_of_another_batch(flag_shape, reduced):
    ou = OrnsteinUhlenbeckExploration(-torch.ones(2), torch.ones(2), action_key=("agent", "action"))
    td = TensorDict({"agent": TensorDict({"action": torch.zeros(4, 2)}, [4]),
                     "is_init": torch.ones(flag_shape, dtype=torch.bool)}, [])
    with pytest.raises(ValueError, match=rf"'is_init' has shape \({reduced[0]},\) where the action's batch is "
                                         r"\(4,\); expected a flag per batch element"):
        act(ou, td, RANDOM)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"theta": -0.1}, r"theta=-0\.1\d* is not supported; expected values finite and >= 0"),
        ({"sigma": -1.0}, r"sigma=-1\.0 is not supported; expected values finite and >= 0"),
        ({"sigma": float("inf")}, r"sigma=inf is not supported"),
        ({"sigma": torch.ones(3)}, r"sigma has shape \(3,\); expected a number or a shape that broadcasts"),
        ({"mu": float("nan")}, r"mu=nan is not supported; expected values finite\."),
        ({"mu": "zero"}, r"mu='zero' is not supported; expected a number or a tensor"),
        ({"dt": 0.0}, r"dt=0\.0 is not supported; expected a finite number > 0"),
        ({"dt": torch.tensor(0.01)}, r"dt=tensor\(0\.0100\) is not supported; expected a finite number > 0"),
        ({"dt": True}, r"dt=True is not supported"),
        ({"low": torch.tensor([-1.0, 1.0])}, r"low=\[-1\.0, 1\.0\] is not below high=\[1\.0, 1\.0\]"),
        ({"low": -torch.ones(3)}, r"high has shape \(2,\) and low \(3,\); expected one shape"),
        ({"noise_key": "action"}, r"action_key='action', noise_key='action', steps_key='_ou_steps' are not "
                                  r"supported; expected three different keys"),
        ({"steps_key": ("_ou_prev_noise",)}, r"expected three different keys"),
    ],
)
def test_ou_rejects_bad_arguments_by_name(kwargs, match):
    args = {"low": -torch.ones(2), "high": torch.ones(2), **kwargs}
    with pytest.raises(ValueError, match=match):
        OrnsteinUhlenbeckExploration(**args)


def _ou_policies(env, theta=0.15, sigma=0.2):
    """The OU policy ``noisy_policy`` builds now, and the one it built before (TorchRL's module)."""
    from cc_torchrl.algorithms.spec import noisy_policy
    from cc_torchrl.envs import action_scale, observation_dim

    torch.manual_seed(0)
    actor = make_deterministic_actor(observation_dim(env), env.action_spec, hidden_sizes=(16,))
    ours = noisy_policy(actor, {"exploration": "ou", "ou_theta": theta, "ou_sigma": sigma}, env)
    low, high = env.action_spec.space.low, env.action_spec.space.high
    theirs = TensorDictSequential(actor, torchrl_ou(low, high, theta, sigma * float(action_scale(env)[0])))
    return actor, ours, theirs


def _check_ou_collected(ours, theirs, actor, resets_per_copy, theta, diffusion):
    assert set(ours.keys(True, True)) == set(theirs.keys(True, True))
    assert not any(str(k).startswith("_ou") for k in ours.keys()), "the collector leaves the private state keys out"
    for key in ("action", ("next", "observation"), "is_init"):
        assert torch.equal(ours[key], theirs[key]), key
    starts = ours["is_init"].squeeze(-1)
    assert (starts.sum(-1) >= resets_per_copy).all(), "each copy started an episode inside the batch"
    # the noise is a carried process: between two steps of an episode, n_t - (1 - theta dt) n_{t-1}
    # is one increment, of standard deviation sigma sqrt(dt) (it would be 1.4 times that if the
    # state were lost between steps)
    noise = (ours["action"] - act(actor, ours.select("observation"), DETERMINISTIC)["action"]).squeeze(-1)
    increments = (noise[..., 1:] - (1 - theta * 0.01) * noise[..., :-1])[~starts[..., 1:]]
    assert abs(float(increments.std()) / diffusion - 1) < 0.15, float(increments.std()) / diffusion


def test_ou_collects_what_the_torchrl_module_collected():
    env = _pendulum()
    actor, ours, theirs = _ou_policies(env)
    assert isinstance(ours[-1], OrnsteinUhlenbeckExploration)
    got, expected = _collect(_pendulum(), ours, 3, frames=300), _collect(_pendulum(), theirs, 3, frames=300)
    # Pendulum's episodes are 200 steps; its action scale is 2
    _check_ou_collected(got, expected, actor, resets_per_copy=2, theta=0.15, diffusion=0.2 * 2 * 0.1)


@pytest.mark.parametrize("name, kwargs, frames, resets", [
    ("Pendulum-v1", {}, 630, 2),                           # the three copies restart at step 200
    ("Pendulum-v1", {"max_episode_steps": 30, "vectorization": "serial"}, 300, 4),
    ("InvertedPendulum-v5", {}, 300, 4),                   # copies fall, and restart, at their own steps
])
def test_ou_collects_what_the_torchrl_module_collected_on_three_copies(name, kwargs, frames, resets):
    from cc_torchrl.envs import action_scale, make_env

    if name.startswith("Inverted"):
        pytest.importorskip("mujoco")
    single = make_env(name, seed=0, **{k: v for k, v in kwargs.items() if k != "vectorization"})
    actor, ours, theirs = _ou_policies(single)  # the pipeline builds its policy from one copy
    got = _collect(make_env(name, seed=0, num_envs=3, **kwargs), ours, 3, frames=frames)
    expected = _collect(make_env(name, seed=0, num_envs=3, **kwargs), theirs, 3, frames=frames)
    assert got.batch_size == (3, frames // 3)
    scale = float(action_scale(single)[0])
    _check_ou_collected(got, expected, actor, resets_per_copy=resets, theta=0.15, diffusion=0.2 * scale * 0.1)
    if name.startswith("Inverted"):
        starts = got["is_init"].squeeze(-1)
        assert not all(torch.equal(starts[0], starts[i]) for i in (1, 2)), "the copies restart at different steps"


def test_ou_evaluation_acts_with_the_actor():
    from cc_torchrl.trainers.builders import build_loss, build_policy
    from cc_torchrl.trainers.evaluation import evaluate
    from tests.conftest import compose_config, tiny

    cfg = compose_config(tiny(["loss.exploration=ou"], "ddpg"))
    env = _pendulum()
    torch.manual_seed(0)
    loss = build_loss(cfg.loss, cfg.network, env, env_name="Pendulum-v1")
    policy = build_policy(loss, cfg.loss, env)
    assert isinstance(policy[-1], OrnsteinUhlenbeckExploration)
    td = env.reset()
    with torch.no_grad(), set_exploration_type(DETERMINISTIC):
        assert torch.equal(policy(td.clone())["action"], loss.actor_network(td.clone())["action"])
    assert evaluate(_pendulum(), policy, episodes=1, max_steps=30) == evaluate(
        _pendulum(), loss.actor_network, episodes=1, max_steps=30)


def test_ou_pickles_for_the_collector_workers():
    import pickle

    low, high = BOUNDS["mixed"]
    ou = OrnsteinUhlenbeckExploration(low, high, theta=0.3, sigma=torch.tensor([0.1, 0.2, 0.3, 0.4]))
    copy = pickle.loads(pickle.dumps(ou))
    for got, expected in zip(ou_steps(copy, low, high, (4,), 5), ou_steps(ou, low, high, (4,), 5), strict=True):
        for key in OU_STATE:
            assert torch.equal(got[key], expected[key]), key


@pytest.mark.parametrize("num_envs", [1, 3])
def test_ddpg_ou_runs_and_resumes_in_the_pipeline(tmp_path, num_envs):
    import json

    from cc_torchrl.trainers.loop import train
    from tests.conftest import compose_config, tiny

    overrides = ["loss.exploration=ou", f"collector.num_envs={num_envs}", "collector.frames_per_batch=48",
                 "collector.init_random_frames=48", "checkpoint.every=96", "eval.episodes=0"]
    train(compose_config(tiny(["collector.total_frames=96", *overrides], "ddpg")), tmp_path)
    summary = train(compose_config(tiny(["resume=true", "collector.total_frames=192", *overrides], "ddpg")), tmp_path)
    assert (summary["frames"], summary["resumed_from_frames"]) == (192, 96)
    assert json.loads((tmp_path / "summary.json").read_text())["frames"] == 192

"""The capturable update (``cudagraphs=True``): the same steps as the checked update, no host reads in what a
CUDA graph captures (the update's passes, the acting policies), its non-finite check on the device, and
cc-train with ``cudagraphs=true``. On the CPU the passes run uncaptured, which is the code a CUDA device
captures."""

import contextlib
import math
import warnings

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import CudaGraphModule
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SoftUpdate

from cc_torchrl.data import make_replay_buffer
from cc_torchrl.envs import make_env
from cc_torchrl.objectives import TD3Loss
from cc_torchrl.trainers import UpdateStep
from cc_torchrl.trainers.builders import build_loss, build_policy
from cc_torchrl.trainers.loop import train
from cc_torchrl.trainers.update import NonFiniteError
from tests.conftest import compose_config, tiny
from tests.objectives.helpers import SPEC, critics, deterministic_actor, make_batch
from tests.trainers.helpers import make_loss, make_step


def filled_buffer(kind, batch):
    rb = make_replay_buffer(kind, size=256, batch_size=16, seed=0)
    rb.extend(batch)
    return rb


def states(step):
    return step.loss.state_dict(), {k: opt.state_dict()["state"] for k, opt in step.optimizers.items()}


def side_by_side(steps, replay, updates, buffer=filled_buffer):
    """Each step's ``updates`` over the same transitions from the same seed: its states, metrics and priorities."""
    data = make_batch(128, seed=1)
    runs = []
    for step in steps:
        rb = buffer(replay, data.clone())
        torch.manual_seed(1)
        metrics = [step(rb) for _ in range(updates)]
        step.check_finite()
        priorities = [rb.sampler._sum_tree[i] for i in range(128)] if replay == "prioritized" else []
        runs.append((states(step), metrics, priorities))
    return runs


CASES = [("ddpg", {}, "uniform"), ("td3", {"policy_delay": 2}, "prioritized"), ("sac", {}, "uniform"),
         ("sac", {"max_grad_norm": 0.5}, "prioritized"), ("sd3", {"sequential": True}, "uniform")]


@pytest.mark.parametrize("name, kwargs, replay", CASES, ids=[f"{n}-{r}-{'-'.join(k) or 'default'}"
                                                               for n, k, r in CASES])
def test_the_capturable_update_takes_the_same_steps_as_the_checked_one(name, kwargs, replay):
    """Four updates from one seed: parameters, optimizer moments, metrics and priorities agree exactly."""
    torch.manual_seed(0)
    checked = make_step(make_loss(name), **kwargs)
    capturable = make_step(make_loss(name), cudagraphs=True, **kwargs)
    capturable.loss.load_state_dict(checked.loss.state_dict())
    ((params_a, optim_a), metrics_a, prio_a), ((params_b, optim_b), metrics_b, prio_b) = side_by_side(
        (checked, capturable), replay, 4)
    assert params_a.keys() == params_b.keys()
    for key in params_a:
        torch.testing.assert_close(params_a[key], params_b[key], rtol=0, atol=0, msg=key)
    torch.testing.assert_close(optim_a, optim_b, rtol=0, atol=0)
    for a, b in zip(metrics_a, metrics_b, strict=True):
        assert a.keys() == b.keys()
        torch.testing.assert_close(a.to_dict(), b.to_dict(), rtol=0, atol=0)
    assert prio_a == prio_b
    if name == "td3":
        assert "loss_actor" in metrics_b[1].keys() and "loss_actor" not in metrics_b[0].keys()


@contextlib.contextmanager
def refusing_host_syncs():
    """Every Python-level read of a tensor's value (``bool``, ``item``, ``float``, ...) raises: on CUDA each is a
    host synchronization, which a capture cannot hold."""
    names = ["__bool__", "item", "tolist", "__float__", "__int__", "__index__", "numpy"]
    saved = {name: getattr(torch.Tensor, name) for name in names}

    def refuse(name):
        def read(self, *args, **kwargs):
            raise AssertionError(f"a host synchronization: Tensor.{name}")
        return read

    try:
        for name in names:
            setattr(torch.Tensor, name, refuse(name))
        yield
    finally:
        for name, method in saved.items():
            setattr(torch.Tensor, name, method)


SYNC_CASES = [("ddpg", {}, "uniform"), ("td3", {"policy_delay": 2}, "prioritized"), ("sac", {}, "prioritized"),
              ("sac", {"max_grad_norm": 0.5}, "uniform"), ("sd3", {"sequential": True}, "uniform"),
              ("sd3", {}, "prioritized")]


@pytest.mark.parametrize("name, kwargs, replay", SYNC_CASES, ids=[f"{n}-{r}-{'-'.join(k) or 'default'}"
                                                                    for n, k, r in SYNC_CASES])
def test_the_passes_read_no_tensor_value_on_the_host(name, kwargs, replay):
    """What a CUDA graph captures: every pass (critics; critics and actor; per pair for SD3's schedule) runs with
    the value reads refused; the checked update, whose guard reads one per optimizer, trips the same check."""
    step = make_step(make_loss(name), cudagraphs=True, **kwargs)
    rb = filled_buffer(replay, make_batch(64, seed=1))
    step(rb)
    step(rb)  # the optimizers' states and the loss's caches exist, as after a capture's warm-up calls
    for pair in (0, 1) if kwargs.get("sequential") else (None,):
        for actor_step in (False, True):
            batch = rb.sample()
            with refusing_host_syncs():
                step._captured(pair, actor_step)(batch)
    checked = make_step(make_loss(name), **kwargs)
    checked(rb)
    with refusing_host_syncs(), pytest.raises(AssertionError, match="a host synchronization: Tensor.__bool__"):
        checked._steps(rb.sample(), 0 if kwargs.get("sequential") else None, False)


POLICIES = [("ddpg", []), ("ddpg", ["loss.exploration=ou"]), ("td3", []), ("sac", []), ("sd3", [])]


@pytest.mark.parametrize("name, overrides", POLICIES, ids=["ddpg", "ddpg-ou", "td3", "sac", "sd3"])
def test_the_acting_policies_read_no_tensor_value_on_the_host(name, overrides):
    """With cudagraphs on CUDA the sync collector has TorchRL capture the acting policy as well (exploring and
    deterministic; OU with its episode-start flag)."""
    cfg = compose_config(tiny(overrides, name))
    env = make_env(cfg.env.name, seed=0)
    policy = build_policy(build_loss(cfg.loss, cfg.network, env, env_name=cfg.env.name), cfg.loss, env)
    td = env.reset()
    td["is_init"] = torch.ones(1, dtype=torch.bool)  # what the InitTracker writes for OU
    for mode in (ExplorationType.RANDOM, ExplorationType.DETERMINISTIC):
        with set_exploration_type(mode):
            policy(td.clone())  # built and warm, as before a capture
            with refusing_host_syncs():
                out = policy(td.clone())
        assert out["action"].shape == env.action_spec.shape


def test_compiled_losses_in_the_capturable_update():
    """compile=true with cudagraphs=true: the compiled losses inside the capturable passes take the steps the
    compiled losses take in the checked update."""
    torch.manual_seed(0)
    steps = [make_step(make_loss("sac"), compile=True, cudagraphs=flag) for flag in (False, True)]
    steps[1].loss.load_state_dict(steps[0].loss.state_dict())
    assert steps[1].graph_warmup == 5  # the capture waits for the compilation
    params = []
    for step in steps:
        rb = filled_buffer("uniform", make_batch(64, seed=1))
        torch.manual_seed(1)
        with torch._inductor.config.patch(fallback_random=True):
            for _ in range(3):
                step(rb)
        step.check_finite()
        params.append(step.loss.state_dict())
    for key in params[0]:
        torch.testing.assert_close(params[0][key], params[1][key], rtol=0, atol=0, msg=key)


def test_a_nan_loss_is_skipped_on_the_device_and_reported_at_the_check():
    step = make_step(make_loss("td3"), policy_delay=2, cudagraphs=True)
    batch = make_batch(64, seed=1)
    batch["next", "reward"][3] = math.nan
    rb = filled_buffer("prioritized", batch)
    rb.sample = lambda: batch[:16].clone()  # the NaN row is in every sample
    params = {k: v.clone() for k, v in step.loss.state_dict().items()}
    step(rb)  # no host synchronization, no error yet
    now = step.loss.state_dict()  # (plus the value estimator, built on the first call)
    for key, value in params.items():
        assert torch.equal(now[key], value), f"{key} moved"
    state = step.optimizers["critic"].state_dict()["state"]
    assert all(float(s["step"]) == 0 and not s["exp_avg"].any() for s in state.values()), "the critic stepped"
    assert all(math.isfinite(rb.sampler._sum_tree[i]) for i in range(64)), "a NaN reached the priorities"
    with pytest.raises(NonFiniteError) as caught:
        step.check_finite()
    err = caught.value
    assert (err.term, err.kind, err.value, err.update, err.since) == ("loss_qvalue", "loss", None, 1, 1)
    assert str(err).startswith(
        "non-finite loss_qvalue at update 1: the optimizers skipped every non-finite step and the run stopped; "
        "no checkpoint had been written yet.")
    step.check_finite()  # reported once: the record starts afresh


def test_an_infinite_actor_gradient_is_skipped_while_the_critic_steps():
    step = make_step(make_loss("td3"), policy_delay=1, cudagraphs=True)
    rb = filled_buffer("uniform", make_batch(64, seed=1))
    step(rb)
    step.check_finite()  # a clean update passes the check
    first = next(iter(step.loss.actor_network_params.values(True, True)))
    hook = first.register_hook(lambda grad: grad * math.inf)
    actor = step.loss.actor_network_params.detach().clone()
    critic = step.loss.qvalue_network_params.detach().clone()
    step(rb)
    step(rb)
    hook.remove()
    assert (actor == step.loss.actor_network_params).all(), "the actor moved"
    assert not (critic == step.loss.qvalue_network_params).all(), "the critic's finite updates were skipped"
    with pytest.raises(NonFiniteError) as caught:
        step.check_finite()
    assert (caught.value.term, caught.value.kind, caught.value.since, caught.value.update) == (
        "loss_actor", "gradient", 2, 3)
    assert str(caught.value).startswith("non-finite gradient of loss_actor at updates 2-3: ")


def test_cudagraphs_needs_fused_adam():
    loss = make_loss("td3")
    optimizers = {"critic": torch.optim.Adam(loss.qvalue_network_params.parameters()),
                  "actor": torch.optim.Adam(loss.actor_network_params.parameters(), fused=True)}
    with pytest.raises(ValueError) as caught:
        UpdateStep(loss, optimizers, SoftUpdate(loss, tau=0.1), cudagraphs=True)
    assert str(caught.value) == (
        "UpdateStep: cudagraphs=True needs fused Adam optimizers (torch.optim.Adam(..., fused=True)), which skip a "
        "non-finite step on the device; the 'critic' optimizer is Adam without fused=True.")


def test_resumed_optimizers_stay_capturable():
    step = make_step(make_loss("sac"))
    rb = filled_buffer("uniform", make_batch(64, seed=1))
    step(rb)
    resumed = make_step(make_loss("sac"), cudagraphs=True)
    resumed.load_state_dict(step.state_dict())  # saved by a run without cudagraphs
    assert all(g["capturable"] for opt in resumed.optimizers.values() for g in opt.param_groups)
    resumed(rb)
    resumed.check_finite()


def test_each_pass_is_what_cuda_graph_module_takes():
    """A function of the batch returning a tensordict of the metrics: CudaGraphModule's tensordict mode (on the
    CPU it passes the call through; on CUDA it replays the capture)."""
    step = make_step(make_loss("sac"), cudagraphs=True)
    rb = filled_buffer("prioritized", make_batch(64, seed=1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # its note that this machine has no CUDA device
        wrapped = CudaGraphModule(step._captured(None, True), in_keys=[], out_keys=[])
    out = wrapped(rb.sample())
    assert isinstance(out, TensorDict) and out.batch_size == torch.Size([])
    assert {"loss_qvalue", "loss_actor", "loss_alpha", "td_error"} <= set(out.keys())
    assert out["td_error"].shape == (16,) and all(v.ndim == 0 for k, v in out.items() if k != "td_error")


def test_cc_train_with_cudagraphs(tmp_path, caplog):
    with caplog.at_level("INFO", logger="cc_torchrl"):
        summary = train(compose_config(tiny(["cudagraphs=true", "replay=prioritized"], "td3")), tmp_path)
    assert summary["frames"] == 300 and math.isfinite(summary["eval_return_mean"])
    assert ("cudagraphs=true on cpu: the update runs uncaptured (CUDA graphs need a CUDA device), with its "
            "non-finite check after each collector batch") in caplog.messages


def test_cc_train_with_cudagraphs_stops_on_a_diverged_update(tmp_path):
    """A learning rate of 1e30 sends the critics to Inf in the first updates; the check after the batch stops the
    run, naming the frame and the last checkpoint."""
    cfg = compose_config(tiny(["cudagraphs=true", "optim.lr=1e30", "checkpoint.every=100"], "td3"))
    with pytest.raises(NonFiniteError) as caught:
        train(cfg, tmp_path)
    err = caught.value
    assert err.term == "loss_qvalue" and err.frame == 150 and err.checkpoint is not None
    assert err.checkpoint.endswith("frames_000000000100")
    assert (err.since, err.update) == (1, 50)  # the batch's 50 updates, the first checked
    assert str(err).startswith(
        "non-finite loss_qvalue at frame 150 (updates 1-50): the optimizers skipped every non-finite step and the "
        f"run stopped; the last checkpoint, {err.checkpoint}, is intact.")


# -- on a CUDA device: the captures themselves (skipped on machines without one) ----------------------------------

needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA graphs need a CUDA device")


def cuda_buffer(kind, batch):
    rb = make_replay_buffer(kind, size=256, batch_size=16, seed=0, device="cuda")
    rb.extend(batch.to("cuda"))
    return rb


def deterministic_loss(name):
    """DDPG, or TD3 without smoothing noise: updates that draw no random numbers, so that the comparison does not
    depend on how a graph draws them."""
    if name == "ddpg":
        return make_loss("ddpg")
    return TD3Loss(deterministic_actor(), critics(2), action_spec=SPEC, policy_noise=0.0)


@needs_cuda
@pytest.mark.parametrize("name, kwargs, replay", [("ddpg", {}, "uniform"), ("td3", {"policy_delay": 2}, "prioritized")])
def test_on_cuda_the_captured_passes_take_the_checked_steps(name, kwargs, replay):
    checked = make_step(deterministic_loss(name).to("cuda"), **kwargs)
    captured = make_step(deterministic_loss(name).to("cuda"), cudagraphs=True, **kwargs)
    captured.loss.load_state_dict(checked.loss.state_dict())
    # six updates: each pass's eager call, its capture, then replays
    ((params_a, _), _, prio_a), ((params_b, _), _, prio_b) = side_by_side((checked, captured), replay, 6, cuda_buffer)
    assert all(isinstance(g, CudaGraphModule) and hasattr(g, "graph") for g in captured._graphs.values())
    assert len(captured._graphs) == (2 if kwargs.get("policy_delay") == 2 else 1)
    for key, value in params_a.items():
        torch.testing.assert_close(params_b[key], value, rtol=1e-5, atol=1e-6, msg=key)
    torch.testing.assert_close(prio_a, prio_b, rtol=1e-5, atol=1e-6)


@needs_cuda
def test_on_cuda_a_replayed_nan_step_is_skipped():
    step = make_step(make_loss("td3").to("cuda"), policy_delay=2, cudagraphs=True)
    clean = cuda_buffer("uniform", make_batch(64, seed=1))
    for _ in range(4):
        step(clean)  # each of the two passes: the eager call and the capture
    step.check_finite()
    batch = make_batch(64, seed=1).to("cuda")
    batch["next", "reward"][3] = math.nan
    poisoned = cuda_buffer("uniform", batch)
    poisoned.sample = lambda: batch[:16].clone()  # the NaN row in every sample
    before = {k: v.clone() for k, v in step.loss.state_dict().items()}
    step(poisoned)  # a replay of the critics' pass: no actor step, no target update
    for key, value in before.items():
        assert torch.equal(step.loss.state_dict()[key], value), f"{key} moved"
    with pytest.raises(NonFiniteError) as caught:
        step.check_finite()
    assert (caught.value.term, caught.value.kind, caught.value.since, caught.value.update) == (
        "loss_qvalue", "loss", 5, 5)


@needs_cuda
@pytest.mark.parametrize("name", ["td3", "sac", "sd3"])
def test_on_cuda_cc_train_with_cudagraphs(tmp_path, name):
    summary = train(compose_config(tiny(["device=cuda", "cudagraphs=true"], name)), tmp_path)
    assert summary["frames"] == 300 and math.isfinite(summary["eval_return_mean"])

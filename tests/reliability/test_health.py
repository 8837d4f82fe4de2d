"""Health warnings: each check fires on the numbers it is about, warns once, then rate-limited, and is logged."""

import json
import logging

import pytest
import torch

from cc_torchrl.trainers.health import CHECKS, HealthMonitor
from cc_torchrl.trainers.loop import train
from tests.conftest import compose_config, tiny

#: numbers of a healthy window: |Q| well inside 2 * max|r| / (1 - gamma) = 2000, twins within 10%, SAC
#: entropy at its target, alpha away from its clamps, TD errors flat
HEALTHY = {"q_mean": -40.0, "q_max": -5.0, "q_min": -80.0, "q_gap": 4.0, "td_error_mean": 2.0, "alpha": 0.2,
           "entropy": -1.0, "log_std_mean": -1.0}
SAC = {"action_dim": 1, "target_entropy": -1.0, "alpha_bounds": (0.01, 1.0)}

#: (check, monitor keyword args, a window that should flag it, words its warning must contain)
SICK = [
    ("q_overestimation", {}, {"q_max": 2500.0}, ["beyond", "env.reward_scale", "target_updater.tau"]),
    ("q_overestimation", {}, {"q_min": -2500.0}, ["beyond", "optim.critic_lr"]),
    ("twin_drift", {}, {"q_gap": 30.0}, ["drift apart", "target_updater.tau", "optim.critic_lr"]),
    ("entropy_collapse", SAC, {"entropy": -6.0, "log_std_mean": -7.0}, ["collapsed", "loss.target_entropy"]),
    ("alpha_pinned", SAC, {"alpha": 0.01}, ["loss.min_alpha=0.01", "loss.target_entropy"]),
    ("alpha_pinned", SAC, {"alpha": 1.0}, ["loss.max_alpha=1.0", "optim.alpha_lr"]),
    ("td_growth", {}, {"td_error_mean": 40.0}, ["TD error grew", "optim.critic_lr", "env.normalize_observations"]),
]


def monitor_after_warmup(**kwargs):
    """gamma 0.99, max|r| = 10 seen, one healthy window already checked (smallest TD error 2)."""
    monitor = HealthMonitor(0.99, **kwargs)
    monitor.observe_rewards(torch.tensor([[-10.0], [3.0], [float("nan")]]))
    assert monitor.max_abs_reward == 10.0
    assert monitor.check([HEALTHY], frame=100) == {f"health/{name}": 0.0 for name in CHECKS}
    return monitor


@pytest.mark.parametrize("name, kwargs, sick, words", SICK, ids=[f"{s[0]}-{list(s[2])[0]}" for s in SICK])
def test_each_check_flags_its_own_trouble_and_says_what_to_try(caplog, name, kwargs, sick, words):
    monitor = monitor_after_warmup(**kwargs)
    with caplog.at_level(logging.WARNING, logger="cc_torchrl"):
        flags = monitor.check([{**HEALTHY, **sick}], frame=200)
    assert {k for k, v in flags.items() if v == 1.0} == {f"health/{name}"}
    (record,) = caplog.records
    assert record.getMessage().startswith(f"health: {name} at frame 200: ")
    assert "usually" in record.getMessage() and "Try" in record.getMessage()
    for word in words:
        assert word in record.getMessage()


def test_healthy_numbers_flag_nothing(caplog):
    monitor = monitor_after_warmup(**SAC)
    with caplog.at_level(logging.WARNING, logger="cc_torchrl"):
        for frame in range(200, 2000, 100):
            assert set(monitor.check([HEALTHY], frame=frame).values()) == {0.0}
    assert caplog.records == [] and set(monitor.counts.values()) == {0}


def test_a_warning_is_given_once_then_rate_limited(caplog):
    monitor = monitor_after_warmup(repeat_every=1000)
    with caplog.at_level(logging.WARNING, logger="cc_torchrl"):
        for frame in range(200, 1400, 100):  # 12 flagged checks
            monitor.check([{**HEALTHY, "q_gap": 30.0}], frame=frame)
    messages = [r.getMessage() for r in caplog.records]
    assert [m.split(":")[1].strip() for m in messages] == ["twin_drift at frame 200", "twin_drift at frame 1200"]
    assert messages[1].endswith("(flagged 9 more time(s) since the last warning)")
    assert monitor.counts["twin_drift"] == 12


def test_the_rate_limit_survives_a_resume(caplog):
    monitor = monitor_after_warmup(repeat_every=1000)
    monitor.check([{**HEALTHY, "q_gap": 30.0}], frame=200)
    resumed = HealthMonitor(0.99, repeat_every=1000)
    resumed.load_state_dict(monitor.state_dict())
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="cc_torchrl"):
        resumed.check([{**HEALTHY, "q_gap": 30.0}], frame=300)
    assert caplog.records == [] and resumed.counts["twin_drift"] == 2 and resumed.max_abs_reward == 10.0


def test_a_run_logs_health_metrics_and_warns_once(tmp_path, caplog):
    """A threshold no pair of critics can meet: every check flags twin drift, one warning is given."""
    cfg = compose_config(tiny(["health.gap_ratio=1e-9", "health.repeat_every=100000", "eval.episodes=0"], "td3"))
    with caplog.at_level(logging.WARNING, logger="cc_torchrl"):
        train(cfg, tmp_path)
    warnings = [r.getMessage() for r in caplog.records if r.getMessage().startswith("health:")]
    assert len(warnings) == 1 and warnings[0].startswith("health: twin_drift at frame 150: ")
    scalars = tmp_path / "logs" / "scalars" / "health"
    assert {p.stem for p in scalars.glob("*.csv")} == set(CHECKS)
    rows = [line.split(",") for line in (scalars / "twin_drift.csv").read_text().splitlines()]
    assert [int(step) for step, _ in rows] == [150, 250] and {float(v) for _, v in rows} == {1.0}
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["health_warnings"] == {**dict.fromkeys(CHECKS, 0), "twin_drift": 2}

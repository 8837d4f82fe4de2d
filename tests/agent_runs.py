"""Tiny trained runs that the agent, cc-eval and video tests share: each is trained once per test session."""

from __future__ import annotations

import json

from cc_torchrl.trainers.loop import train
from tests.conftest import compose_config, tiny

#: name -> the overrides of a tiny Pendulum run (300 frames, evaluations and checkpoints at 150 and 300)
RUNS = {
    # SAC, each evaluation's first episode filmed; CSV logs
    "sac_video": ["eval.video=true"],
    # TD3 with observation normalization, no logs
    "td3_norm": ["env.normalize_observations=true", "env.normalization_frames=50", "logger=none"],
    # SD3 (its acting rule asks its critics), one segment of 150 frames
    "sd3_short": ["collector.total_frames=150", "logger=none"],
}

_trained: dict = {}


def trained_run(tmp_path_factory, name: str):
    """``(run_dir, summary)`` of the run ``name`` (its loss the name's first word), trained the first time it is
    asked for."""
    if name not in _trained:
        loss, overrides = name.split("_")[0], RUNS[name]
        run_dir = tmp_path_factory.mktemp(name)
        train(compose_config(tiny(overrides, loss)), run_dir)
        _trained[name] = run_dir, json.loads((run_dir / "summary.json").read_text())
    return _trained[name]

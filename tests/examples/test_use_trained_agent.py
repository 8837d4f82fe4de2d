import importlib.util
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "use_trained_agent.py"


def test_use_trained_agent_runs_on_a_tiny_budget(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("use_trained_agent", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = module.main(["--run-dir", str(tmp_path), "--total-frames", "300", "--overrides",
                          "collector.frames_per_batch=50", "collector.init_random_frames=100", "optim.batch_size=32",
                          "network.hidden_sizes=[32,32]", "eval.episodes=1", "checkpoint.every=150",
                          "logger=none"])
    printed = capsys.readouterr().out
    assert result["frames"] == 300 and result["export_matches"] is True
    # a 200-step Pendulum episode returns between 200 * -16.3 and 0, in TorchRL and in gymnasium
    assert -16.3 * 200 <= result["torchrl_return"] <= 0 and -16.3 * 200 <= result["gym_return"] <= 0
    assert "TorchRL rollout of 200 steps" in printed and (tmp_path / "policy.pt2").is_file()

"""The benchmarks run (on toy sizes), write their tables and give their baselines the options they take."""

import pytest

from tests.conftest import run_benchmark


def test_update_throughput_runs_every_contender_and_writes_its_table(tmp_path):
    out = tmp_path / "update_throughput.md"
    run_benchmark("update_throughput", "--rounds", "1", "--seconds", "0.05", "--hidden", "8", "8", "--batch-size",
                  "8", "--sd3-hidden", "8", "8", "--sd3-batch-size", "4", "--plain", "--markdown", str(out))
    rows = [line for line in out.read_text().splitlines() if line.startswith("| ") and "---" not in line]
    assert [row.split(" | ")[:2] for row in rows] == [["| loss", "modules"]] + [
        [f"| {name}", shape] for shape in ("builders", "user") for name in ("DDPG", "TD3", "SAC", "SD3")]
    assert "plain PyTorch updates/s" in rows[0] and "cc_torchrl generic updates/s" in rows[0]
    assert "cc_torchrl unblocked updates/s" in rows[0]
    assert out.read_text().startswith("Command: `python -m benchmarks.update_throughput --rounds 1")


def test_the_learning_benchmark_gives_sb3_only_the_overrides_it_can_express():
    from benchmarks.learning import sb3_options

    assert sb3_options(["loss.n_step=3"]) == ["--n-step=3"]
    assert sb3_options([]) == []
    with pytest.raises(ValueError, match=r"override 'replay.size=25000' has no Stable-Baselines3 counterpart"):
        sb3_options(["loss.n_step=3", "replay.size=25000"])


def test_the_sb3_baseline_with_n_step_uses_sb3s_n_step_buffer():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer

    from benchmarks.sb3_baseline import build

    plain, nstep = build("td3", "Pendulum-v1", 0, 1000), build("td3", "Pendulum-v1", 0, 1000, n_step=3)
    assert type(plain.replay_buffer) is ReplayBuffer
    assert isinstance(nstep.replay_buffer, NStepReplayBuffer)
    assert (nstep.replay_buffer.n_steps, nstep.replay_buffer.gamma) == (3, 0.99)


def test_the_end_to_end_benchmark_reads_the_learning_phase_from_the_run_s_log(tmp_path):
    """Frames/s between the first row past the warm-up and the last; the update share over the windows
    in between, not the one that ends at the first row."""
    from benchmarks.end_to_end import learning_phase

    scalars = tmp_path / "logs" / "scalars"
    (scalars / "train").mkdir(parents=True)
    (scalars / "time").mkdir()
    # cumulative frames/s since the start: 1000 frames at 10 s, 1500 at 15 s, 2000 at 17.5 s, 2500 at 20 s
    (scalars / "train" / "fps.csv").write_text("1000,100\n1500,100\n2000,114.28571428571429\n2500,125\n")
    (scalars / "time" / "update_share.csv").write_text("1000,0.1\n1500,0.5\n2000,0.8\n2500,0.9\n")
    fps, share = learning_phase(tmp_path, warmup=1000)
    assert fps == pytest.approx(1000 / 5.0) and share == pytest.approx(0.85)
    with pytest.raises(ValueError, match="logged 1 train/fps row"):
        learning_phase(tmp_path, warmup=2000)

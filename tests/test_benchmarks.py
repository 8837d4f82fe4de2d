"""The speed benchmarks run (on toy sizes) and write their tables; the figures themselves are not tested."""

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

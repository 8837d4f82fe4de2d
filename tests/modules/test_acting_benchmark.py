"""``benchmarks.acting_step`` runs (on toy sizes) and writes its table; the figures themselves are not tested."""

import json

from tests.conftest import run_benchmark


def test_acting_step_times_every_policy_before_and_after(tmp_path):
    out, data = tmp_path / "acting_step.md", tmp_path / "acting_step.json"
    run_benchmark("acting_step", "--rounds", "1", "--calls", "5", "--sizes", "8-8", "--threads", "1",
                  "--markdown", str(out), "--json", str(data))
    rows = [line for line in out.read_text().splitlines() if line.startswith("| ") and "---" not in line]
    assert [row.split(" | ")[:2] for row in rows] == [["| policy", "hidden"]] + [
        [f"| {label}", "8-8"] for label in ("TD3 Gaussian", "SAC sampling", "SD3 Q rule + Gaussian", "DDPG OU")]
    assert out.read_text().startswith("Command: `python -m benchmarks.acting_step --rounds 1")
    recorded = json.loads(data.read_text())
    assert [row["policy"] for row in recorded["rows"]] == ["td3", "sac", "sd3", "ddpg"]
    assert all(row["before us"] > 0 and row["after us"] > 0 for row in recorded["rows"])

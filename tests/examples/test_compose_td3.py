import importlib.util
import math
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "compose_td3.py"


def test_compose_td3_runs_on_a_tiny_budget(capsys):
    spec = importlib.util.spec_from_file_location("compose_td3", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = module.main(
        ["--total-frames", "400", "--init-random-frames", "200", "--batch-size", "32", "--hidden", "32",
         "--eval-episodes", "1"]
    )
    printed = capsys.readouterr().out
    assert "evaluation return" in printed and "updates 200" in printed
    # a Pendulum episode lasts 200 steps with rewards in [-16.3, 0]
    assert math.isfinite(result) and -16.3 * 200 <= result <= 0

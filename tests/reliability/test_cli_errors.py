"""cc-train ends a user error with exit status 2 and one message line, no traceback, nothing written. (A resume
with nothing to resume from: ``tests/test_resume.py``.)"""

import pytest

from tests.cli import cc_train
from tests.conftest import tiny

CASES = [
    (["optim.lr=-1"], "optim.lr=-1.0 is not supported; expected a number > 0."),
    (["env.name=CartPole-v1"], "env.name='CartPole-v1' has action space Discrete(2); expected a bounded continuous "
                               "gymnasium Box (float, finite low < high in every dimension)."),
]


@pytest.mark.parametrize("overrides, message", CASES, ids=[c[0][0] for c in CASES])
def test_user_error_is_one_line_and_a_non_zero_exit(tmp_path, overrides, message):
    run = tmp_path / "run"
    result = cc_train(*tiny(overrides), f"hydra.run.dir={run}", cwd=tmp_path)
    assert result.returncode == 2
    assert result.stderr.splitlines() == ["cc-train: error: " + message.format(run=run)]
    assert "Traceback" not in result.stdout + result.stderr
    assert not (run / "summary.json").exists() and not (run / "checkpoints").exists()
    assert not (run / "logs").exists()


def test_hydra_full_error_keeps_the_traceback(tmp_path):
    result = cc_train(*tiny(["optim.lr=-1"]), f"hydra.run.dir={tmp_path / 'run'}", cwd=tmp_path,
                      env={"HYDRA_FULL_ERROR": "1"})
    assert result.returncode != 0
    assert "Traceback (most recent call last)" in result.stderr
    assert "ConfigError: optim.lr=-1.0 is not supported; expected a number > 0." in result.stderr

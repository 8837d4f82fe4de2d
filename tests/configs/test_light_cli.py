"""cc-train's help, its config and its compose-time errors answer without importing torch, TorchRL or gymnasium."""

import subprocess
import sys

import pytest

HEAVY = ("torch", "torchrl", "tensordict", "gymnasium", "matplotlib")

PROBE = """
import sys
sys.argv = ["cc-train", *sys.argv[1:]]
from cc_torchrl.train import main
try:
    main()
except SystemExit as stop:
    code = stop.code
else:
    code = 0
heavy = [m for m in {heavy!r} if m in sys.modules]
print("HEAVY", heavy, "CODE", code, file=sys.stderr)
"""


def probe(*argv):
    cmd = [sys.executable, "-c", PROBE.format(heavy=HEAVY), *argv]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    last = result.stderr.strip().splitlines()[-1]
    return result, last


@pytest.mark.parametrize("argv, code", [
    (["--help"], 0),
    (["loss=td3", "--help"], 0),
    (["--cfg", "job"], 0),
    (["env=pendulm"], 2),
    (["optim.lr=fast"], 2),
    (["loss.gamma_=0.9"], 2),
    (["env=pendulm", "--help"], 2),
])
def test_imports_nothing_heavy(argv, code):
    result, last = probe(*argv)
    assert last == f"HEAVY [] CODE {code}", result.stderr[-2000:]


def test_help_lists_the_groups_and_the_composed_config():
    result, _ = probe("loss=td3", "--help")
    out = result.stdout
    assert "loss: ddpg, sac, sd3, td3\n" in out and "env: ant, halfcheetah" in out
    assert "schema" not in out and "hydra/" not in out, "only the groups a user picks options from"
    assert "  name: td3\n" in out and "  policy_noise: 0.2\n" in out, "the config that the overrides compose"
    assert out.startswith("cc-train: off-policy continuous control") and "Use --hydra-help" in out


def test_the_configs_import_no_algorithm_and_config_error_has_one_home():
    """The schemas read the loss group from the registry when it is used: importing the configs imports no
    algorithm (the algorithms import their base, cc_torchrl.configs.loss, from below them), and ConfigError is
    defined in cc_torchrl.configs.errors and public as cc_torchrl.configs.ConfigError only."""
    code = ("import sys, cc_torchrl.configs as c, cc_torchrl.configs.errors as e, cc_torchrl.configs.schema as s\n"
            "print(sorted(m for m in sys.modules if m.startswith('cc_torchrl.algorithms')), "
            "c.ConfigError is e.ConfigError, hasattr(s, 'ConfigError'), list(c.GROUP_SCHEMAS['loss']))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.stdout.strip() == "[] True False ['ddpg', 'td3', 'sac', 'sd3']", result.stderr[-2000:]

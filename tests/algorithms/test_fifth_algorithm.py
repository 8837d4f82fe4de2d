"""Adding an algorithm is one spec file: a fifth one (TD3 with a single critic) trains from the command line."""

import contextlib
import json
import textwrap

from tests.cli import cc_train
from tests.conftest import tiny

#: The worked example of the docs' architecture page, as a user writes it: a spec file that
#: registers the algorithm and starts cc-train.
SPEC_FILE = textwrap.dedent('''
    """TD3 with one critic: no clipped double-Q, the rest as TD3."""
    from dataclasses import dataclass

    from cc_torchrl.algorithms import AlgorithmSpec, register
    from cc_torchrl.algorithms.td3 import TD3LossConfig
    from cc_torchrl.objectives import TD3Loss


    @dataclass
    class OneCriticTD3Config(TD3LossConfig):
        name: str = "td3_one"
        num_qvalue_nets: int = 1  #: one critic


    register(AlgorithmSpec(name="td3_one", loss_class=TD3Loss, config=OneCriticTD3Config,
                           noise_keys=("policy_noise", "noise_clip")))

    if __name__ == "__main__":
        from cc_torchrl.train import main

        main()
''')


@contextlib.contextmanager
def registry_kept():
    """The algorithm registry and the ``loss`` options of Hydra's ConfigStore as they were: ``python td3_one.py``
    runs in this process, and adds its algorithm to both."""
    from hydra.core.config_store import ConfigStore

    from cc_torchrl.algorithms import ALGORITHMS

    algorithms, repo = dict(ALGORITHMS), ConfigStore.instance().repo
    options = dict(repo["loss"]) if "loss" in repo else None
    try:
        yield
    finally:
        ALGORITHMS.clear()
        ALGORITHMS.update(algorithms)
        if options is None:
            repo.pop("loss", None)
        else:
            repo["loss"] = options


def test_a_fifth_algorithm_trains_from_its_spec(tmp_path):
    """``python td3_one.py <overrides>`` (in this process: the spec file run as ``__main__``)."""
    (tmp_path / "td3_one.py").write_text(SPEC_FILE)
    run = tmp_path / "run"
    overrides = [o for o in tiny(loss="td3_one") if not o.startswith("loss.num_samples")]
    with registry_kept():
        result = cc_train(*overrides, f"hydra.run.dir={run}", cwd=tmp_path, script=tmp_path / "td3_one.py")
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["loss"] == "td3_one" and summary["frames"] == 300
    config = (run / ".hydra" / "config.yaml").read_text()
    assert "name: td3_one" in config and "num_qvalue_nets: 1" in config
    # its keys are validated like any algorithm's
    with registry_kept():
        bad = cc_train(*overrides, "loss.num_qvalue_nets=0", f"hydra.run.dir={tmp_path / 'bad'}", cwd=tmp_path,
                       script=tmp_path / "td3_one.py")
    assert bad.returncode == 2
    assert "loss.num_qvalue_nets=0 is not supported; expected an integer >= 1." in bad.stderr
    from cc_torchrl.algorithms import ALGORITHMS

    assert "td3_one" not in ALGORITHMS, "the registry is as it was"


def test_the_registry_drives_the_pipeline_s_tables():
    from cc_torchrl.algorithms import ALGORITHMS
    from cc_torchrl.configs import GROUP_SCHEMAS
    from cc_torchrl.trainers.builders import LOSSES

    assert list(GROUP_SCHEMAS["loss"]) == list(ALGORITHMS) == list(LOSSES)
    for name, spec in ALGORITHMS.items():
        assert GROUP_SCHEMAS["loss"][name] is spec.config and LOSSES[name] is spec.loss_class
        assert spec.config().name == name
    assert [name for name, spec in ALGORITHMS.items() if spec.pairs > 1] == ["sd3"]

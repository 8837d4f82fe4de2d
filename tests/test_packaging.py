"""What ``pip install .`` ships: every package of the source tree (a wheel holds only the packages that
pyproject.toml lists)."""

import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_every_subpackage_is_listed_in_pyproject():
    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(init.parent.relative_to(REPO).parts)
             for top in ("cc_torchrl", "hydra_plugins") for init in (REPO / top).rglob("__init__.py")}
    assert found - listed == set(), f"packages missing from pyproject.toml's [tool.setuptools] packages: {found - listed}"
    # the configs, shipped from conf/ as cc_torchrl.conf; Hydra's plugin namespace (no __init__.py of its own)
    assert listed - found == {"cc_torchrl.conf", "hydra_plugins"}

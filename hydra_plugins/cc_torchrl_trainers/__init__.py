"""cc_torchrl's losses as options of TorchRL's trainer config system: ``loss=cc_ddpg|cc_td3|cc_sac|cc_sd3``.

TorchRL's config-driven trainers (``torchrl.trainers.algorithms.configs``, its
``sota-implementations/*_trainer/train.py`` scripts) pick the loss from the ``loss`` config
group of Hydra's ``ConfigStore``. Hydra imports this package when it scans the
``hydra_plugins`` namespace for plugins, in every Hydra app, and finds two plugins here:

* :class:`TorchRLTrainersSearchPath` appends :data:`SOURCE` to an app's config search path
  when the app is one of TorchRL's trainer apps (see :func:`serves`), and to no other app:
  ``cc-train``'s own groups gain nothing.
* :class:`TorchRLLossSource` is the config source behind :data:`SOURCE`: it serves the four
  nodes of :data:`OPTIONS` in the ``loss`` group, each a dataclass that subclasses TorchRL's
  ``LossConfig`` of the same algorithm (defined in ``_losses``; SD3 extends TD3's).

Nothing here imports torch or TorchRL: ``_losses`` (whose leading underscore keeps Hydra's
plugin scan from importing it) is imported when an app loads one of the nodes. The config
classes are also reachable from Python, as attributes of this package (for instance
``hydra_plugins.cc_torchrl_trainers.CCTD3LossConfig``).
"""

from __future__ import annotations

import sys
from typing import Any

from hydra.core.config_search_path import ConfigSearchPath
from hydra.core.object_type import ObjectType
from hydra.plugins.config_source import ConfigLoadError, ConfigResult, ConfigSource
from hydra.plugins.search_path_plugin import SearchPathPlugin

__all__ = [
    "GROUP",
    "OPTIONS",
    "SOURCE",
    "TorchRLLossSource",
    "TorchRLTrainersSearchPath",
    "serves",
    "CCDDPGLossConfig",
    "CCTD3LossConfig",
    "CCSACLossConfig",
    "CCSD3LossConfig",
]

#: The config group the nodes are options of: TorchRL's.
GROUP = "loss"
#: The options served, each with the TorchRL ``LossConfig`` it extends.
OPTIONS = {"cc_ddpg": "DDPGLossConfig", "cc_td3": "TD3LossConfig", "cc_sac": "SACLossConfig", "cc_sd3": "TD3LossConfig"}
#: The config source's scheme and the search-path entry this plugin appends.
SCHEME = "cc-torchrl"
SOURCE = f"{SCHEME}://hydra_plugins.cc_torchrl_trainers"
#: Imported by TorchRL's trainer scripts before Hydra starts; it fills the ConfigStore with TorchRL's groups.
TORCHRL_CONFIGS = "torchrl.trainers.algorithms.configs"
#: ``cc-train``'s primary config (``@hydra.main(config_path=...)``, ``initialize_config_module``).
CC_TRAIN_CONFIGS = "pkg://cc_torchrl.conf"

_CLASSES = {"CCDDPGLossConfig", "CCTD3LossConfig", "CCSACLossConfig", "CCSD3LossConfig"}


def serves(search_path: ConfigSearchPath) -> bool:
    """Whether the app of ``search_path`` gets the ``cc_*`` loss options.

    It does when TorchRL's trainer config system is loaded (``torchrl.trainers.algorithms.configs``
    imported before Hydra starts, as TorchRL's trainer scripts do) and the app is not
    ``cc-train`` (whose primary config is ``pkg://cc_torchrl.conf``).
    """
    if TORCHRL_CONFIGS not in sys.modules:
        return False
    return all(element.path != CC_TRAIN_CONFIGS for element in search_path.get_path())


class TorchRLTrainersSearchPath(SearchPathPlugin):
    """Appends :data:`SOURCE` to the search path of TorchRL's trainer apps (see :func:`serves`)."""

    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:  # noqa: D102 (Hydra's)
        if serves(search_path):
            search_path.append(provider="cc_torchrl", path=SOURCE)


def _option(config_path: str) -> str | None:
    """``"cc_td3"`` for ``"loss/cc_td3"`` (or ``"loss/cc_td3.yaml"``), ``None`` for anything else."""
    path = config_path.strip("/")
    if path.endswith(".yaml"):
        path = path[: -len(".yaml")]
    group, _, name = path.rpartition("/")
    return name if group == GROUP and name in OPTIONS else None


class TorchRLLossSource(ConfigSource):
    """The config source of :data:`SOURCE`: one group, ``loss``, holding the nodes of :data:`OPTIONS`."""

    @staticmethod
    def scheme() -> str:  # noqa: D102 (Hydra's)
        return SCHEME

    def available(self) -> bool:  # noqa: D102 (Hydra's)
        return True

    def is_group(self, config_path: str) -> bool:  # noqa: D102 (Hydra's)
        return config_path.strip("/") in ("", GROUP)

    def is_config(self, config_path: str) -> bool:  # noqa: D102 (Hydra's)
        return _option(config_path) is not None

    def list(self, config_path: str, results_filter: ObjectType | None) -> list[str]:  # noqa: D102 (Hydra's)
        path = config_path.strip("/")
        if path == "" and results_filter in (None, ObjectType.GROUP):
            return [GROUP]
        if path == GROUP and results_filter in (None, ObjectType.CONFIG):
            return sorted(OPTIONS)
        return []

    def load_config(self, config_path: str) -> ConfigResult:  # noqa: D102 (Hydra's)
        from omegaconf import OmegaConf

        option = _option(config_path)
        if option is None:
            raise ConfigLoadError(
                f"{config_path!r} is not a config of {SOURCE}; expected one of {[f'{GROUP}/{o}' for o in OPTIONS]}."
            )
        from hydra_plugins.cc_torchrl_trainers._losses import NODES

        return ConfigResult(
            provider=self.provider,
            path=self.full_path(),
            config=OmegaConf.structured(NODES[option]),
            header={"package": None},
        )


def __getattr__(name: str) -> Any:
    # the config classes subclass TorchRL's: importing them imports TorchRL's config system,
    # which only the apps that use them should pay for (and see in their ConfigStore)
    if name in _CLASSES:
        from hydra_plugins.cc_torchrl_trainers import _losses

        return getattr(_losses, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

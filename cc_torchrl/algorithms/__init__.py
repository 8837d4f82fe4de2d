"""The algorithms ``cc-train`` trains, one spec each, in one registry.

Adding an algorithm is one spec file -- a loss config schema and an
:class:`~cc_torchrl.algorithms.spec.AlgorithmSpec` passed to :func:`register` -- plus its
config YAML (or none: :func:`register` also stores the schema as the ``loss`` option of that
name). The docs' architecture page shows a worked example.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping

from cc_torchrl.algorithms.spec import AlgorithmSpec

__all__ = [
    "ALGORITHMS",
    "AlgorithmSpec",
    "register",
    "spec_of",
    "spec_named",
    "RegistryView",
    "DDPG",
    "TD3",
    "SAC",
    "SD3",
    "DDPGLossConfig",
    "TD3LossConfig",
    "SACLossConfig",
    "SD3LossConfig",
]

#: ``loss.name`` -> its spec, in registration order.
ALGORITHMS: dict[str, AlgorithmSpec] = {}


def register(spec: AlgorithmSpec, *, store: bool = True) -> AlgorithmSpec:
    """Add ``spec`` to the registry; with ``store``, also make its schema the ``loss=<name>`` option.

    The built-in algorithms have YAML options under ``conf/loss/`` and register with
    ``store=False``.
    """
    if spec.name in ALGORITHMS and ALGORITHMS[spec.name] is not spec:
        raise ValueError(f"algorithm name={spec.name!r} is already registered; expected a new name.")
    ALGORITHMS[spec.name] = spec
    if store:
        from hydra.core.config_store import ConfigStore

        ConfigStore.instance().store(group="loss", name=spec.name, node=spec.config)
    return spec


def spec_named(name: str) -> AlgorithmSpec:
    """The spec registered as ``name``.

    Raises:
        ValueError: no algorithm of that name is registered.
    """
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise ValueError(f"algorithm name={name!r} is not registered; expected one of {sorted(ALGORITHMS)}.") from None


class RegistryView(Mapping):
    """``name -> getattr(spec, field)`` for every registered algorithm, live (it grows with the registry).

    Examples:
        >>> RegistryView("pairs")["sd3"]
        2
    """

    def __init__(self, field: str) -> None:
        self.field = field

    def __getitem__(self, name: str):
        return getattr(ALGORITHMS[name], self.field)

    def __iter__(self) -> Iterator[str]:
        return iter(ALGORITHMS)

    def __len__(self) -> int:
        return len(ALGORITHMS)


def spec_of(loss) -> AlgorithmSpec:
    """The spec whose loss class ``loss`` is (the most recently registered, for a shared class).

    Examples:
        >>> from cc_torchrl.objectives import SACLoss
        >>> spec_of.__doc__ is not None and "sac" in ALGORITHMS
        True
    """
    for spec in reversed(list(ALGORITHMS.values())):
        if type(loss) is spec.loss_class:
            return spec
    raise ValueError(f"loss={type(loss).__name__} has no registered algorithm; expected one of "
                     f"{[s.loss_class.__name__ for s in ALGORITHMS.values()]}.")


# the built-in algorithms register themselves on import, in this order
from cc_torchrl.algorithms.ddpg import DDPG, DDPGLossConfig  # noqa: E402
from cc_torchrl.algorithms.td3 import TD3, TD3LossConfig  # noqa: E402
from cc_torchrl.algorithms.sac import SAC, SACLossConfig  # noqa: E402
from cc_torchrl.algorithms.sd3 import SD3, SD3LossConfig  # noqa: E402

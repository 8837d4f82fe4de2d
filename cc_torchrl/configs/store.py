"""Hydra's ``ConfigStore``: where the schemas are registered for composition, and the resolvers the
YAML files use.

The schemas live in their own groups, ``schema`` (the top-level :class:`TrainConfig`) and
``schema/<group>``, apart from the groups a user picks options from: ``env=...`` lists and accepts only
the YAML options under ``conf/env``, each of which starts from its schema in its defaults list
(``- /schema/env/env@_here_``), and ``cc-train --help`` lists only those groups.
"""

from __future__ import annotations

from cc_torchrl.configs.schema import GROUP_SCHEMAS, TrainConfig

__all__ = ["register_configs", "warmup_frames", "SCHEMA_GROUP"]

#: the ConfigStore group holding the schemas (``schema/config`` and ``schema/<group>/<name>``)
SCHEMA_GROUP = "schema"


def warmup_frames(frames: int, *, _root_=None) -> int:
    """``${cc.warmup:N}``: a preset's random warm-up, ``N`` frames, or a tenth of the run's budget
    (``collector.total_frames``, else ``env.default_frames``) where that is fewer: the papers'
    10,000 warm-up frames of a million-frame run, 800 of the 8,000 frames of the default Pendulum run.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> register_configs()
        >>> cfg = OmegaConf.create({"env": {"default_frames": 8000}, "collector": {"total_frames": None,
        ...                         "init_random_frames": "${cc.warmup:10000}"}})
        >>> cfg.collector.init_random_frames
        800
        >>> cfg.collector.total_frames = 1_000_000
        >>> cfg.collector.init_random_frames
        10000
    """
    total = _root_.collector.total_frames if _root_ is not None else None
    if total is None and _root_ is not None:
        total = _root_.env.default_frames
    return int(frames) if total is None else min(int(frames), int(total) // 10)


def _user_groups() -> str:
    """``${cc.groups:}``, for ``cc-train --help``: the groups a user picks options from, not the schemas."""
    from hydra.core.global_hydra import GlobalHydra

    hydra = GlobalHydra.instance().hydra
    if hydra is None:
        return ""

    # the top-level groups only, as Hydra's own listing would show them (which walks every nested group, the
    # schemas' and Hydra's, and takes seconds)
    loader = hydra.config_loader
    groups = sorted(g for g in loader.list_groups("") if g not in ("hydra", SCHEMA_GROUP))
    return "".join(f"{g}: {', '.join(sorted(loader.get_group_options(g)))}\n" for g in groups
                   if loader.get_group_options(g))


def register_configs() -> None:
    """Store every schema in Hydra's ``ConfigStore`` (``schema/config`` and ``schema/<group>/<name>``),
    and register the resolvers ``cc.warmup`` (:func:`~cc_torchrl.configs.store.warmup_frames`) and
    ``cc.groups``.

    Examples:
        >>> from hydra.core.config_store import ConfigStore
        >>> register_configs()
        >>> sorted(ConfigStore.instance().list("schema/env"))
        ['env.yaml']
    """
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    cs = ConfigStore.instance()
    cs.store(group=SCHEMA_GROUP, name="config", node=TrainConfig)
    for group, schemas in GROUP_SCHEMAS.items():
        for name, schema in schemas.items():
            cs.store(group=f"{SCHEMA_GROUP}/{group}", name=name, node=schema)
    OmegaConf.register_new_resolver("cc.warmup", warmup_frames, replace=True)
    OmegaConf.register_new_resolver("cc.groups", _user_groups, replace=True)

"""Hydra's ``ConfigStore``: where the schemas are registered for composition."""

from __future__ import annotations

from cc_torchrl.configs.schema import GROUP_SCHEMAS, TrainConfig

__all__ = ["register_configs"]


def register_configs() -> None:
    """Store every schema in Hydra's ``ConfigStore`` (``base_config`` and ``<group>/base_<name>``)."""
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(name="base_config", node=TrainConfig)
    for group, schemas in GROUP_SCHEMAS.items():
        for name, schema in schemas.items():
            cs.store(group=group, name=f"base_{name}", node=schema)

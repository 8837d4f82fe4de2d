"""``cc-train``: the Hydra entry point (also ``python -m cc_torchrl.train``).

Examples::

    cc-train                                   # SAC on Pendulum-v1
    cc-train loss=sd3 replay=prioritized env=hopper
    cc-train -m loss=td3,sac seed=0,1,2        # a sweep
"""

from __future__ import annotations

import logging

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from cc_torchrl.configs import register_configs

log = logging.getLogger("cc_torchrl")

register_configs()


@hydra.main(version_base="1.3", config_path="pkg://cc_torchrl.conf", config_name="config")
def main(cfg: DictConfig) -> float:
    """Train one configuration; returns the final evaluation return (for sweepers)."""
    from cc_torchrl.trainers.loop import train

    run_dir = HydraConfig.get().runtime.output_dir
    summary = train(cfg, run_dir)
    log.info(
        "done: %d frames in %.0f s, evaluation return %.1f; results in %s",
        summary["frames"],
        summary["wall_time_s"],
        summary["eval_return_mean"],
        run_dir,
    )
    return summary["eval_return_mean"]


if __name__ == "__main__":
    main()

"""The keys a resumed run may change, defined once: the resume check (:mod:`cc_torchrl.trainers.resume`) reads
them, ``cc-train --help`` says them (its footer's ``${cc.resume_free:}``) and the docs list them.

The standard library only, so that the command line answers at once.
"""

from __future__ import annotations

from cc_torchrl._words import and_join

__all__ = ["RESUME_FREE", "is_free", "free_text"]

#: The keys a resumed run may change: the settings that no saved state depends on. A key names itself and every
#: key under it. Every other key (the loss, the networks, the environment, the replay buffer, the target updater,
#: the seed, the batch size, the weight decay) is the checkpoint's, and a change is refused. The error messages,
#: ``cc-train --help`` and the list in the docs are made from this tuple.
RESUME_FREE = (
    "optim.lr", "optim.actor_lr", "optim.critic_lr", "optim.alpha_lr", "optim.max_grad_norm", "optim.utd_ratio",
    "env.reward_scale", "env.default_frames", "collector", "eval", "logger", "checkpoint", "health", "device",
    "compile", "cudagraphs", "resume",
)


def is_free(key: str) -> bool:
    """Whether a resumed run may change ``key`` (see :data:`RESUME_FREE`).

    Examples:
        >>> is_free("optim.lr"), is_free("eval.every"), is_free("optim.batch_size"), is_free("loss.gamma")
        (True, True, False, False)
    """
    return any(key == free or key.startswith(free + ".") for free in RESUME_FREE)


def _said(key: str) -> str:
    """How a sentence names a dotted key of :data:`RESUME_FREE`: the learning rates and the budget by their
    meaning, every other key by itself."""
    if key.rpartition(".")[2] == "lr" or key.endswith("_lr"):
        return "the learning rates"
    return "the budget" if key == "env.default_frames" else key


def free_text(free: tuple[str, ...] = RESUME_FREE) -> str:
    """What a resume may change, in words: the dotted keys of ``free`` one by one, then its whole groups as
    settings (``resume`` itself is left out).

    Examples:
        >>> free_text(("optim.lr", "optim.critic_lr", "optim.utd_ratio", "eval", "device", "resume"))
        'on resume only the learning rates, optim.utd_ratio and the eval and device settings may change'
    """
    leaves = list(dict.fromkeys(_said(key) for key in free if "." in key))
    groups = [key for key in free if "." not in key and key != "resume"]
    settings = [f"the {and_join(groups)} settings"] if groups else []
    return f"on resume only {and_join(leaves + settings)} may change"

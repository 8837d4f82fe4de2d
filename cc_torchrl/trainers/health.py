"""Training-health warnings read from the diagnostics the losses return.

The losses return detached diagnostics with every update (``q_mean``, ``q_max``, ``q_min``,
``q_gap``, ``target_mean``, ``td_error_mean``; SAC adds ``alpha``, ``entropy`` and
``log_std_mean``). :class:`HealthMonitor` reads a window of them at every logging step and flags
the usual seeds of trouble:

``q_overestimation``
    ``|Q|`` beyond what the rewards seen so far can explain:
    ``|Q| > q_margin * (max|r| + alpha * |entropy|) / (1 - gamma) + 1``.
``twin_drift``
    the twin critics drifting apart: mean gap ``> gap_ratio * max(|mean Q|, max|r|)``.
``entropy_collapse``
    SAC's entropy ``entropy_margin`` nats per action dimension below its target.
``alpha_pinned``
    SAC's learned temperature sitting at ``min_alpha`` or ``max_alpha``.
``td_growth``
    the mean TD error above ``td_growth`` times its smallest value so far, and above ``max|r|``.

Each flag warns once through the ``cc_torchrl`` logger, saying what it usually means and what
to try; while it persists it repeats at most once every ``repeat_every`` frames (with the count
of checks that flagged it in between). Every check also returns ``health/<name>`` (1.0 flagged,
0.0 not) for the metrics logger.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence

import torch

__all__ = ["HealthMonitor", "CHECKS"]

log = logging.getLogger("cc_torchrl")

#: The names of the health checks (each logged as ``health/<name>``).
CHECKS = ("q_overestimation", "twin_drift", "entropy_collapse", "alpha_pinned", "td_growth")
#: absolute slack of the Q bound, for the first updates of a run whose rewards are all ~0
Q_ATOL = 1.0


class HealthMonitor:
    """Flags runaway Q values, drifting twin critics, SAC entropy collapse, pinned alpha, growing TD errors.

    Args:
        gamma: the discount factor, for the largest return rewards can explain.

    Keyword Args:
        action_dim: action dimensions (SAC's entropy margin is per dimension).
        target_entropy: SAC's target entropy; ``None`` turns the entropy check off.
        alpha_bounds: SAC's ``(min_alpha, max_alpha)`` when the temperature is learned; ``None``
            (or ``None`` bounds) turns the pinned-alpha check off.
        q_margin: threshold of ``q_overestimation`` (see the module docstring).
        gap_ratio: threshold of ``twin_drift``.
        entropy_margin: threshold of ``entropy_collapse``.
        td_growth: threshold of ``td_growth``.
        repeat_every: frames between two repeats of the same warning.
        logger: where the warnings go.

    Examples:
        >>> monitor = HealthMonitor(gamma=0.9)
        >>> monitor.observe_rewards(torch.tensor([1.0, -2.0]))
        >>> flags = monitor.check([{"q_mean": 5.0, "q_max": 12.0, "q_min": -1.0, "td_error_mean": 1.0}], frame=100)
        >>> flags["health/q_overestimation"]
        0.0
        >>> flags = monitor.check([{"q_mean": 5.0, "q_max": 90.0, "q_min": -1.0, "td_error_mean": 1.0}], frame=200)
        >>> flags["health/q_overestimation"], monitor.counts["q_overestimation"]
        (1.0, 1)
    """

    def __init__(
        self,
        gamma: float,
        *,
        action_dim: int = 1,
        target_entropy: float | None = None,
        alpha_bounds: tuple[float | None, float | None] | None = None,
        q_margin: float = 2.0,
        gap_ratio: float = 0.5,
        entropy_margin: float = 4.0,
        td_growth: float = 10.0,
        repeat_every: int = 10_000,
        logger: logging.Logger = log,
    ) -> None:
        if not 0.0 <= gamma < 1.0:
            raise ValueError(f"loss.gamma={gamma!r} is not supported; expected a number in [0, 1).")
        self.gamma = gamma
        self.action_dim = action_dim
        self.target_entropy = target_entropy
        self.alpha_bounds = alpha_bounds or (None, None)
        self.q_margin, self.gap_ratio = q_margin, gap_ratio
        self.entropy_margin, self.td_growth = entropy_margin, td_growth
        self.repeat_every = repeat_every
        self.logger = logger
        self.max_abs_reward = 0.0
        self.min_td_error = math.inf
        self.counts = dict.fromkeys(CHECKS, 0)  # checks that flagged, per name
        self._last_warned: dict[str, int] = {}
        self._since_warned = dict.fromkeys(CHECKS, 0)

    # -- state (checkpointed with the run) ---------------------------------------------------

    def state_dict(self) -> dict:
        """What a resumed run needs to continue the same checks and rate limits."""
        return {
            "max_abs_reward": self.max_abs_reward,
            "min_td_error": self.min_td_error,
            "counts": dict(self.counts),
            "last_warned": dict(self._last_warned),
            "since_warned": dict(self._since_warned),
        }

    def load_state_dict(self, state: Mapping) -> None:
        """Restore what :meth:`state_dict` saved."""
        self.max_abs_reward = float(state["max_abs_reward"])
        self.min_td_error = float(state["min_td_error"])
        self.counts.update(state["counts"])
        self._last_warned = dict(state["last_warned"])
        self._since_warned.update(state["since_warned"])

    # -- inputs ------------------------------------------------------------------------------

    def observe_rewards(self, reward: torch.Tensor) -> None:
        """Track the largest ``|r|`` collected so far (non-finite rewards are left to the NaN guard)."""
        reward = reward.detach()
        finite = reward[torch.isfinite(reward)]
        if finite.numel():
            self.max_abs_reward = max(self.max_abs_reward, float(finite.abs().max()))

    @staticmethod
    def summarize(window: Sequence[Mapping]) -> dict[str, float]:
        """Window means of every scalar diagnostic, with ``q_max`` as the largest and ``q_min`` as the smallest."""
        keys = {k for metrics in window for k in metrics.keys()}
        out = {}
        for key in keys:
            values = [float(m[key]) for m in window if key in m.keys()]
            reduce = max if key == "q_max" else min if key == "q_min" else (lambda v: sum(v) / len(v))
            out[key] = reduce(values)
        return out

    # -- the checks --------------------------------------------------------------------------

    def _findings(self, s: Mapping[str, float]) -> dict[str, str]:
        """``name -> warning text`` for every check that fails on the summarized window ``s``."""
        found = {}
        r_max = self.max_abs_reward
        horizon = 1.0 / (1.0 - self.gamma)
        entropy_bonus = abs(s.get("alpha", 0.0) * s.get("entropy", 0.0))
        if "q_max" in s and "q_min" in s:
            q_abs = max(abs(s["q_max"]), abs(s["q_min"]))
            bound = self.q_margin * (r_max + entropy_bonus) * horizon + Q_ATOL
            if not q_abs <= bound:
                found["q_overestimation"] = (
                    f"Q values reach {q_abs:.4g}, beyond the {bound:.4g} that the rewards seen so far can explain "
                    f"(max |r| = {r_max:.4g}, gamma = {self.gamma}). The critics are overestimating or diverging; "
                    "this usually means rewards that are too large or targets that move too fast. Try a smaller "
                    "env.reward_scale, a smaller target_updater.tau, a smaller optim.critic_lr, or "
                    "env.normalize_observations=true."
                )
        if "q_gap" in s and "q_mean" in s:
            scale = max(abs(s["q_mean"]), r_max)
            if s["q_gap"] > self.gap_ratio * scale:
                found["twin_drift"] = (
                    f"the twin critics drift apart: their mean gap {s['q_gap']:.4g} is "
                    f"{s['q_gap'] / max(scale, 1e-12):.0%} of max(|Q|, max |r|) = {scale:.4g}. The critics no "
                    "longer agree on the values, which usually means targets that move too fast or too large a "
                    "critic learning rate. Try a smaller target_updater.tau, a smaller optim.critic_lr, a "
                    "smaller env.reward_scale, or env.normalize_observations=true."
                )
        if self.target_entropy is not None and "entropy" in s:
            floor = self.target_entropy - self.entropy_margin * self.action_dim
            if s["entropy"] < floor:
                log_std = f", mean log-std {s['log_std_mean']:.3g}" if "log_std_mean" in s else ""
                found["entropy_collapse"] = (
                    f"SAC's policy entropy collapsed to {s['entropy']:.4g}, far below its target "
                    f"{self.target_entropy:.4g}{log_std}. The policy has stopped exploring, which usually "
                    "means a temperature that cannot keep up or a target entropy that is too low. Try a higher "
                    "loss.target_entropy, a loss.min_alpha, a smaller optim.actor_lr, or "
                    "env.normalize_observations=true."
                )
        low, high = self.alpha_bounds
        if "alpha" in s:
            for key, bound in (("min_alpha", low), ("max_alpha", high)):
                if bound is not None and math.isclose(s["alpha"], bound, rel_tol=1e-3):
                    found["alpha_pinned"] = (
                        f"SAC's temperature is pinned at its clamp loss.{key}={bound} (alpha = {s['alpha']:.4g}). "
                        "This usually means the automatic temperature wants to go further than the clamp allows, "
                        "so the entropy no longer tracks loss.target_entropy. Try another loss.target_entropy, a "
                        "wider loss.min_alpha/loss.max_alpha, or a different optim.alpha_lr."
                    )
        if "td_error_mean" in s:
            td = s["td_error_mean"]
            if td > self.td_growth * self.min_td_error and td > r_max:
                found["td_growth"] = (
                    f"the mean TD error grew to {td:.4g}, {td / self.min_td_error:.3g} times its smallest value "
                    f"so far ({self.min_td_error:.4g}). The critics are chasing targets that run away, which "
                    "usually means too large a learning rate or rewards, or targets that move too fast. Try a "
                    "smaller optim.critic_lr, a smaller env.reward_scale, a smaller target_updater.tau, "
                    "optim.max_grad_norm, or env.normalize_observations=true."
                )
            if math.isfinite(td) and td > 0:
                self.min_td_error = min(self.min_td_error, td)
        return found

    def check(self, window: Sequence[Mapping] | Mapping[str, float], frame: int) -> dict[str, float]:
        """Check a window of per-update metrics (or its :meth:`summarize`), warn, and return the flags.

        Returns:
            ``{"health/<name>": 1.0 or 0.0}`` for every check in :data:`CHECKS`.
        """
        stats = window if isinstance(window, Mapping) else self.summarize(window)
        found = self._findings(stats)
        for name, text in found.items():
            self.counts[name] += 1
            last = self._last_warned.get(name)
            if last is None or frame - last >= self.repeat_every:
                repeats = self._since_warned[name]
                again = f" (flagged {repeats} more time(s) since the last warning)" if repeats else ""
                self.logger.warning("health: %s at frame %d: %s%s", name, frame, text, again)
                self._last_warned[name] = frame
                self._since_warned[name] = 0
            else:
                self._since_warned[name] += 1
        return {f"health/{name}": float(name in found) for name in CHECKS}

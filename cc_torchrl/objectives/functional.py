"""The pure math of the losses, as plain tensor functions.

Every function here is free of modules and tensordicts, so each can be checked against
numbers computed by hand. The loss modules call them; nothing else in a loss computes a
formula.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = [
    "td0_target",
    "smoothed_target_action",
    "smoothed_candidates",
    "gaussian_log_density",
    "softmax_operator",
    "softmax_weights",
    "effective_sample_size",
    "sac_soft_value",
    "tanh_normal_rsample",
    "temperature_loss",
]


def td0_target(reward: Tensor, terminated: Tensor, next_value: Tensor, gamma: float | Tensor) -> Tensor:
    """One-step Bellman target ``r + gamma * (1 - terminated) * V(s')``.

    Only ``terminated`` stops bootstrapping: a transition cut by a time limit (truncated, not
    terminated) still bootstraps from its next state. A terminated transition's target is its
    reward, whatever ``next_value`` holds there.

    Args:
        reward: rewards, any shape.
        terminated: termination flags, broadcastable to ``reward``.
        next_value: value of the next state, broadcastable to ``reward``.
        gamma: discount factor.

    Returns:
        The target, with the broadcast shape of the inputs.

    Examples:
        >>> td0_target(torch.tensor([1.0, 1.0]), torch.tensor([False, True]),
        ...            torch.tensor([10.0, 10.0]), 0.9)
        tensor([10.,  1.])
    """
    return torch.where(terminated.bool(), reward, reward + gamma * next_value)


def smoothed_target_action(
    action: Tensor,
    noise: Tensor,
    noise_clip: float | Tensor,
    low: Tensor,
    high: Tensor,
) -> Tensor:
    """TD3's target policy smoothing: ``clip(a + clip(noise, -c, c), low, high)``.

    Bounds are per action dimension; nothing assumes every dimension has the same range.

    Args:
        action: the target actor's action, ``[..., A]``.
        noise: unclipped Gaussian noise (already scaled by its standard deviation),
            broadcastable to ``action``.
        noise_clip: ``c``, in action units (a scalar or one value per dimension).
        low: lower action bounds, ``[A]``.
        high: upper action bounds, ``[A]``.

    Returns:
        The smoothed action, inside ``[low, high]``.

    Examples:
        >>> smoothed_target_action(torch.tensor([0.9, -0.2]), torch.tensor([0.3, -0.8]),
        ...                        0.5, -torch.ones(2), torch.ones(2))
        tensor([ 1.0000, -0.7000])
    """
    noise_clip = torch.as_tensor(noise_clip, dtype=noise.dtype, device=noise.device)
    clipped = torch.maximum(torch.minimum(noise, noise_clip), -noise_clip)
    return torch.maximum(torch.minimum(action + clipped, high), low)


def smoothed_candidates(
    action: Tensor,
    num_samples: int,
    policy_noise: float | Tensor,
    noise_clip: float | Tensor,
    low: Tensor,
    high: Tensor,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, Tensor]:
    """Draw ``K`` smoothed candidate actions around each target action (SD3, steps 2-3).

    Args:
        action: target actions ``mu``, ``[..., A]``.
        num_samples: ``K``.
        policy_noise: ``sigma``, the noise standard deviation in action units.
        noise_clip: ``c``, in action units.
        low: lower action bounds, ``[A]``.
        high: upper action bounds, ``[A]``.
        generator: optional random generator.

    Returns:
        ``(candidates, noise)``, both ``[..., K, A]``; ``noise`` is the unclipped ``epsilon``
        whose density the importance-sampling correction uses.

    Examples:
        >>> cand, eps = smoothed_candidates(torch.zeros(3, 2), 5, 0.2, 0.5,
        ...                                 -torch.ones(2), torch.ones(2))
        >>> cand.shape, eps.shape
        (torch.Size([3, 5, 2]), torch.Size([3, 5, 2]))
    """
    mu = action.unsqueeze(-2)
    shape = (*action.shape[:-1], num_samples, action.shape[-1])
    standard = torch.randn(shape, dtype=action.dtype, device=action.device, generator=generator)
    noise = standard * torch.as_tensor(policy_noise, dtype=action.dtype, device=action.device)
    return smoothed_target_action(mu, noise, noise_clip, low, high), noise


def gaussian_log_density(noise: Tensor, std: float | Tensor) -> Tensor:
    """Log density of ``noise`` under ``N(0, std^2 I)``, summed over the last dimension.

    A zero standard deviation has no density; the importance-sampling correction is then a
    constant, so zero is returned. The choice is made on the device, without a host
    synchronization (the update can be captured in a CUDA graph).

    Examples:
        >>> gaussian_log_density(torch.zeros(1, 2), 1.0)
        tensor([-1.8379])
        >>> gaussian_log_density(torch.ones(1, 2), torch.tensor([0.0, 1.0]))
        tensor([0.])
    """
    std = torch.as_tensor(std, dtype=noise.dtype, device=noise.device).expand(noise.shape[-1:])
    zero = std == 0
    std = torch.where(zero, torch.ones_like(std), std)
    z = noise / std
    log_norm = torch.log(std).sum() + 0.5 * noise.shape[-1] * math.log(2 * math.pi)
    density = -0.5 * z.pow(2).sum(-1) - log_norm
    return torch.where(zero.any(), torch.zeros_like(density), density)


def softmax_weights(q: Tensor, beta: float, log_density: Tensor | None = None) -> Tensor:
    """Normalized weights of the softmax operator over the last dimension.

    ``w_k = exp(beta * (q_k - max_j q_j)) / p(eps_k)``, normalized to sum to one. The
    computation runs in log space, so a large ``beta * |q|`` cannot overflow.

    Args:
        q: values of the ``K`` candidates, ``[..., K]``.
        beta: inverse temperature, ``>= 0``.
        log_density: optional log density of each candidate's noise, ``[..., K]``; when given,
            each weight is divided by its density (importance sampling).

    Returns:
        Weights ``[..., K]`` that sum to one over the last dimension.
    """
    logits = beta * q
    if log_density is not None:
        logits = logits - log_density
    return torch.softmax(logits, dim=-1)


def softmax_operator(q: Tensor, beta: float, log_density: Tensor | None = None) -> Tensor:
    """SD3's softmax value operator ``V = sum_k w_k q_k / sum_k w_k`` over the last dimension.

    ``beta -> 0`` gives the mean of the candidates, ``beta -> inf`` their maximum.

    Args:
        q: values of the ``K`` candidates, ``[..., K]``.
        beta: inverse temperature, ``>= 0``.
        log_density: optional log density of each candidate's unclipped noise, ``[..., K]``.

    Returns:
        ``V``, shape ``[...]``.

    Examples:
        >>> q = torch.tensor([[1.0, 2.0, 3.0]])
        >>> softmax_operator(q, 0.0)
        tensor([2.])
        >>> softmax_operator(q, 1e4)
        tensor([3.])
    """
    return (softmax_weights(q, beta, log_density) * q).sum(-1)


def effective_sample_size(weights: Tensor) -> Tensor:
    """Kish's effective number of samples ``1 / sum_k p_k^2`` of normalized weights.

    ``K`` for uniform weights, ``1`` when one candidate takes all the weight.

    Examples:
        >>> effective_sample_size(torch.tensor([0.25, 0.25, 0.25, 0.25]))
        tensor(4.)
    """
    return 1.0 / weights.pow(2).sum(-1)


def sac_soft_value(q_min: Tensor, log_prob: Tensor, alpha: Tensor | float) -> Tensor:
    """SAC's soft state value ``min_i Q_i(s, a) - alpha * log pi(a | s)``.

    Examples:
        >>> sac_soft_value(torch.tensor([1.0]), torch.tensor([-2.0]), 0.5)
        tensor([2.])
    """
    return q_min - alpha * log_prob


def tanh_normal_rsample(
    loc: Tensor, scale: Tensor, mid: Tensor | None = None, half: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    r"""A reparameterized draw of a tanh-squashed Gaussian and its log-density.

    With :math:`u = \mu + \sigma \epsilon`, :math:`\epsilon \sim \mathcal N(0, I)`, the action is
    :math:`a = m + h \tanh(u)` (``mid`` :math:`m` and ``half`` :math:`h` map :math:`(-1, 1)` onto
    the action bounds; both ``None`` for bounds of :math:`\pm 1`) and

    .. math::

        \log \pi(a) = \sum_j \Big[-\tfrac12 \epsilon_j^2 - \log \sigma_j - \tfrac12 \log 2\pi
            - 2\big(\log 2 - u_j - \operatorname{softplus}(-2 u_j)\big) - \log h_j\Big],

    the Gaussian density at :math:`u` and the tanh Jacobian in its stable form. This is the
    density of TorchRL's :class:`~torchrl.modules.TanhNormal` drawn by
    ``rsample_and_log_prob``, with the same noise call (one seed, the same draw), written as
    one function instead of distribution objects built on every call. The action is TorchRL's
    bit for bit, TorchRL's operations in its order, except where the tanh saturates (TorchRL
    clamps it to :math:`\pm(1 - r)`, :math:`r` the dtype's resolution; here it is not
    clamped); the log-density agrees to float rounding. It never inverts the tanh, so
    saturated actions stay finite. The action is the draw that
    :class:`~cc_torchrl.modules.TanhNormalSampler` acts with (one private function makes
    both), less the sampler's clamp.

    Args:
        loc: :math:`\mu`, ``[..., A]``.
        scale: :math:`\sigma > 0`, ``[..., A]``.
        mid: :math:`(\text{high} + \text{low}) / 2`, ``[A]``, or ``None``.
        half: :math:`(\text{high} - \text{low}) / 2`, ``[A]``, or ``None``.

    Returns:
        ``(action, log_prob)``, ``[..., A]`` and ``[...]``.

    Examples:
        >>> torch.manual_seed(0)
        <torch._C.Generator object at ...>
        >>> action, log_prob = tanh_normal_rsample(torch.zeros(3, 2), torch.ones(3, 2))
        >>> action.shape, log_prob.shape, bool(action.abs().max() < 1)
        (torch.Size([3, 2]), torch.Size([3]), True)
    """
    action, eps, pre = _tanh_normal_draw(loc, scale, mid, half)
    # the terms without a gradient first: -eps^2 / 2 - log(2 pi) / 2 - 2 log 2 (- log h)
    const = eps.square().mul_(-0.5).sub_(0.5 * math.log(2 * math.pi) + 2 * math.log(2.0))
    if half is not None:
        const = const - half.log()
    # 2 (u + softplus(-2u)) = 2 log(e^u + e^-u), in one stable operation
    log_prob = torch.add(const, torch.logaddexp(pre, -pre), alpha=2).sub_(scale.log()).sum(-1)
    return action, log_prob


def _tanh_normal_draw(
    loc: Tensor,
    scale: Tensor | None,
    mid: Tensor | None,
    half: Tensor | None,
    limit: float | None = None,
    *,
    keep_noise: bool = True,
) -> tuple[Tensor, Tensor | None, Tensor]:
    r"""TorchRL's :class:`~torchrl.modules.TanhNormal` draw: ``(action, eps, pre)``.

    ``eps`` is one standard normal draw of ``loc``'s shape, ``pre = eps * scale + loc`` and
    ``action = half * tanh(pre) + mid`` (the tanh alone where ``half`` is ``None``), clamped
    to :math:`\pm` ``limit`` before the affine map where ``limit`` is given. Each step is
    TorchRL's operation in its order (the draw of ``Normal.rsample``, its ``loc + eps * scale``,
    the safe tanh's clamp, the affine transform's ``loc + scale * x``), so that one seed gives
    TorchRL's actions bit for bit. With ``scale=None`` nothing is drawn (``eps`` is ``None``,
    ``pre`` is ``loc``): the distribution's ``deterministic_sample``. The one implementation
    of both :func:`tanh_normal_rsample` (the loss's draw, no ``limit``) and
    :class:`~cc_torchrl.modules.TanhNormalSampler` (the acting step, with its ``limit`` and
    ``keep_noise=False``).

    ``keep_noise=True`` keeps ``eps`` (the log-density reads it) and draws it in TorchRL's
    row-major order whatever ``loc``'s layout; ``keep_noise=False`` returns ``eps=None``, draws
    with ``torch.randn_like(loc)`` (row-major too for a contiguous ``loc`` and for a slice of
    the network's output, as an actor writes it; a dense ``loc`` of another layout is filled
    in its own) and scales the draw in place: two operations' cost fewer on every acting step.
    """
    if scale is None:
        eps, pre = None, loc
    elif keep_noise:
        eps = torch.randn_like(loc, memory_format=torch.contiguous_format)
        pre = (eps * scale).add_(loc)
    else:
        eps, pre = None, torch.randn_like(loc).mul_(scale).add_(loc)
    action = pre.tanh()
    if limit is not None:
        action = action.clamp(-limit, limit)
    if half is not None:
        action = (half * action).add_(mid)
    return action, eps, pre


def temperature_loss(log_alpha: Tensor, log_prob: Tensor, target_entropy: Tensor | float) -> Tensor:
    """SAC's temperature loss ``-log(alpha) * (log pi(a|s) + target_entropy)``, per sample.

    ``log_prob`` is treated as a constant: only ``log_alpha`` gets a gradient.

    Examples:
        >>> temperature_loss(torch.tensor(0.0), torch.tensor([1.0]), -1.0)
        tensor([-0.])
    """
    return -log_alpha * (log_prob.detach() + target_entropy)

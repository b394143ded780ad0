"""The action shield (``model.action_shield``): which of the 17 actions a UAV can see to be safe.

A move collides when its end point or midpoint leaves the map or lies in an obstacle cell
(:func:`sagmcs.env.physics.move`). Every such point lies within v_max cells of the UAV, well
inside its local window, whose obstacle channel marks obstacles and off-map cells; the UAV's
position and velocity are in its self features. So each UAV can predict, from its own
observation alone, which actions would hit something: the shield removes those actions from
acting (exploration included) and from the learner's bootstrap targets. Where every action would
collide (rare: flying fast at a wall) nothing is removed.

    allowed = allowed_actions(cfg.env, obs)        # (E, U, 17) bool
    q = mask_blocked(q, allowed)                   # blocked actions' Q → a large negative value
"""

from __future__ import annotations

import numpy as np
import torch

from sagmcs.config import EnvConfig
from sagmcs.env.physics import NUM_ACTIONS, integrate

#: The value a blocked action's Q takes: exp(Q/α) underflows to 0 and it never wins an argmax,
#: while entropies and log-sum-exps stay finite (no inf − inf).
BLOCKED_Q = -1e9

_ACTIONS = np.arange(NUM_ACTIONS)


def allowed_actions(cfg: EnvConfig, obs: dict[str, np.ndarray]) -> np.ndarray:
    """(…, 17) bool: True where the action's move stays on the map and off obstacles, as the
    UAV's own observation shows (``obs["local"]`` (…, 3, S, S) and ``obs["self"]`` (…, F), any
    leading shape). Rows where no action is safe are all True."""
    local, own = np.asarray(obs["local"]), np.asarray(obs["self"])
    lead = own.shape[:-1]
    S = local.shape[-1]
    R = S // 2
    xy = own[..., 0:2].astype(np.float64) * cfg.map_size
    v = own[..., 2:4].astype(np.float64) * cfg.speed_limit
    _, disp = integrate(cfg, v[..., None, :], np.broadcast_to(_ACTIONS, lead + (NUM_ACTIONS,)))
    centre = np.floor(xy)[..., None, :]
    obstacle = local[..., 1, :, :].reshape(lead + (S * S,)) > 0
    safe = np.ones(lead + (NUM_ACTIONS,), dtype=bool)
    for fraction in (1.0, 0.5):
        point = xy[..., None, :] + fraction * disp
        offset = np.clip(np.floor(point) - centre + R, 0, S - 1).astype(np.int64)
        flat = offset[..., 0] * S + offset[..., 1]
        safe &= ~np.take_along_axis(obstacle, flat, axis=-1)
    return safe | ~safe.any(-1, keepdims=True)


def mask_blocked(q: torch.Tensor, allowed: np.ndarray | torch.Tensor | None) -> torch.Tensor:
    """``q`` (…, 17) with the blocked actions' values set to :data:`BLOCKED_Q`; ``allowed`` None
    leaves it as it is."""
    if allowed is None:
        return q
    allowed = torch.as_tensor(allowed, device=q.device)
    return torch.where(allowed, q, torch.full((), BLOCKED_Q, dtype=q.dtype, device=q.device))


__all__ = ["BLOCKED_Q", "allowed_actions", "mask_blocked"]

"""The action shield (``model.action_shield``): which of the 17 actions a UAV can see to be safe.

A move collides when its end point or midpoint leaves the map or lies in an obstacle cell
(:func:`sagmcs.env.physics.move`). Every such point lies within v_max cells of the UAV, well
inside its local window, whose obstacle channel marks obstacles and off-map cells; the UAV's
position and velocity are in its self features. So each UAV can predict, from its own
observation alone, which actions would hit something: the shield removes those actions from
acting (exploration included) and from the learner's bootstrap targets. Where every action would
collide (rare: flying fast at a wall) nothing is removed.

    allowed = allowed_actions(cfg.env, obs)        # (E, U, 17) bool, from numpy observations
    q = mask_blocked(q, allowed)                   # blocked actions' Q → a large negative value

:func:`safe_moves` is the same on tensors (float64 inside, as the env's dynamics): the ONNX
export puts it into the exported graph, so an exported shielded policy masks its own output.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from sagmcs.config import EnvConfig
from sagmcs.env.physics import NUM_ACTIONS, fly, thrust

#: The value a blocked action's Q takes: exp(Q/α) underflows to 0 and it never wins an argmax,
#: while entropies and log-sum-exps stay finite (no inf − inf).
BLOCKED_Q = -1e9


@dataclass(frozen=True)
class Dynamics:
    """What the shield needs of the env's flight model (DESIGN §1.2), in cells and steps."""

    map_size: float
    speed_limit: float
    accel: float
    drag: float

    @classmethod
    def of(cls, cfg: EnvConfig) -> "Dynamics":
        return cls(float(cfg.map_size), float(cfg.speed_limit), float(cfg.accel), float(cfg.drag))


def safe_moves(local: Tensor, own: Tensor, dyn: Dynamics) -> Tensor:
    """(…, 17) bool: True where the action's move stays on the map and off obstacles, as the
    UAV's own observation shows (``local`` (…, 3, S, S), ``own`` its self features (…, F), any
    leading shape). Rows where no action is safe are all True."""
    xy = own[..., 0:2].double() * dyn.map_size
    v = own[..., 2:4].double() * dyn.speed_limit
    thrusts = torch.from_numpy(thrust(dyn.accel, np.arange(NUM_ACTIONS)))         # (17, 2)
    _, disp = fly(v[..., None, :], thrusts, dyn.drag, dyn.speed_limit)
    S = local.shape[-1]
    R = S // 2
    obstacle = (local[..., 1, :, :] > 0).flatten(-2)                                 # (…, S·S)
    centre = torch.floor(xy)[..., None, :]
    safe = None
    for fraction in (1.0, 0.5):
        offset = torch.clamp(torch.floor(xy[..., None, :] + fraction * disp) - centre + R, 0, S - 1)
        offset = offset.long()
        hit = torch.gather(obstacle, -1, offset[..., 0] * S + offset[..., 1])
        safe = ~hit if safe is None else safe & ~hit
    return safe | ~safe.any(-1, keepdim=True)


def allowed_actions(cfg: EnvConfig, obs: dict[str, np.ndarray]) -> np.ndarray:
    """:func:`safe_moves` of a numpy observation dict (``obs["local"]``, ``obs["self"]``)."""
    local = torch.from_numpy(np.ascontiguousarray(obs["local"]))
    own = torch.from_numpy(np.ascontiguousarray(obs["self"]))
    return safe_moves(local, own, Dynamics.of(cfg)).numpy()


def mask_blocked(q: Tensor, allowed: np.ndarray | Tensor | None) -> Tensor:
    """``q`` (…, 17) with the blocked actions' values set to :data:`BLOCKED_Q`; ``allowed`` None
    leaves it as it is."""
    if allowed is None:
        return q
    allowed = torch.as_tensor(allowed, device=q.device)
    return torch.where(allowed, q, torch.full((), BLOCKED_Q, dtype=q.dtype, device=q.device))


__all__ = ["BLOCKED_Q", "Dynamics", "allowed_actions", "mask_blocked", "safe_moves"]

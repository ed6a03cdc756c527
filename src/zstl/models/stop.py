"""The stop head: per decoder step, the logit of "the task is still running here".

``LinearStopHead`` reads the step's decoder state alone. A plan on the 0.1 m and 5 degree
grids must stop on one exact step, and a linear read-out of the state has to count the
steps itself. ``ProgressStopHead`` also reads, per step, how far the plan has already
driven and turned (its own clamped mean commands before that step, detached) and the
quantities the numeral reader finds in the instruction, in the same units: metres, and
right angles as ``models/numerals.FEATURE_SCALE`` scales them. An MLP over both can learn
"still running while the distance driven is short of the distance asked" for every
wording at once. It reads no labels: the progress is the plan's own, the quantities the
instruction's.

``LengthStopHead`` reads one length per plan, ``L`` steps from a linear read-out of the
mean decoder state, and adds ``slope * (L - t - 1/2)`` to the per-step read-out of step t:
the count of the steps is given, and what is learnt is one number per plan, which every
step's loss trains. With the per-step term at zero the plan runs ``round(L)`` steps; for
"drive 1.7 m" at full speed that is a linear function of the quantity, which one read-out
serves for every distance, seen or not.

``CountingStopHead`` is the per-step read-out of the task's length minus the step's index,
``slope * (L_t - t - 1/2)`` with ``L_t`` a linear read-out of step t's state in steps.
The step's index is otherwise known to the decoder only through its learned query, one
vector per step with no order between them, so the linear head learns the threshold of
every step apart, from the few tasks that end near it (of the straight drives, only
``forward``'s longest end at steps 21-30). With the count subtracted, a state whose read-out grows with the task's
length, the same at every step, stops every length on its step.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from zstl.models.numerals import FEATURE_SCALE, UNITS

# Inputs in tenths of their unit: one 0.1 m step of distance, or about one step of turning, is one.
FEATURE_GAIN = 10.0
PROGRESS_FEATURES = 4  # distance and heading change so far, signed and absolute
STATE_FEATURES = 32  # the decoder state's projection beside the progress features


class LinearStopHead(nn.Linear):
    """(B, T, d) decoder states -> (B, T) running logits: one linear read-out per step."""

    def __init__(self, dim: int) -> None:
        super().__init__(dim, 1)

    def forward(self, h: Tensor, mu: Tensor | None = None, quantities: tuple[Tensor, Tensor] | None = None) -> Tensor:
        return super().forward(h).squeeze(-1)


class ProgressStopHead(nn.Module):
    """(B, T, d) states, (B, T, 3) mean commands and the instruction's quantities -> (B, T) logits.

    Args:
        dim: decoder width.
        metres_per_step: distance of one full-speed step, ``v_max * dt``.
        right_angles_per_step: heading change of one full-rate step, ``w_max * dt / (pi / 2)``.
        max_numerals: quantity slots read (``numerals.numeral_features``).
        hidden: MLP width.
    """

    def __init__(
        self, dim: int, *, metres_per_step: float, right_angles_per_step: float, max_numerals: int, hidden: int = 64
    ) -> None:
        super().__init__()
        if metres_per_step <= 0 or right_angles_per_step <= 0:
            raise ValueError(f"step sizes must be > 0, got {metres_per_step} and {right_angles_per_step}")
        self.max_numerals = max_numerals
        # commands (v, 0, omega) -> (metres, 0, right angles) per step, in FEATURE_SCALE units
        scale = [metres_per_step / FEATURE_SCALE["length"], 0.0, right_angles_per_step * 90.0 / FEATURE_SCALE["angle"]]
        self.register_buffer("step_scale", torch.tensor(scale), persistent=False)
        self.state = nn.Linear(dim, STATE_FEATURES)
        in_features = STATE_FEATURES + PROGRESS_FEATURES + max_numerals * (2 + len(UNITS))
        self.mlp = nn.Sequential(nn.Linear(in_features, hidden), nn.GELU(), nn.Linear(hidden, 1))

    def progress(self, mu: Tensor) -> Tensor:
        """(B, T, 4): distance and heading change executed before each step, signed and absolute."""
        step = mu.detach().clamp(-1.0, 1.0) * self.step_scale.to(mu.dtype)  # (B, T, 3), as executed
        before = torch.cumsum(step, dim=1) - step  # exclusive: what the steps before t did
        moved = before[..., [0, 2]]  # (B, T, 2) metres, right angles
        return torch.cat([moved, moved.abs()], dim=-1) * FEATURE_GAIN

    def quantity_features(self, quantities: tuple[Tensor, Tensor], batch: int) -> Tensor:
        """(B, N * (2 + |UNITS|)): each slot's one-hot unit (empty first) and its scaled value."""
        units, values = quantities  # (B, N) long, (B, N) float
        if units.shape != (batch, self.max_numerals):
            raise ValueError(f"expected quantities of shape ({batch}, {self.max_numerals}), got {tuple(units.shape)}")
        one_hot = nn.functional.one_hot(units, 1 + len(UNITS)).float()  # (B, N, 1 + U)
        return torch.cat([one_hot, values[..., None].float() * FEATURE_GAIN], dim=-1).flatten(1)

    def forward(self, h: Tensor, mu: Tensor, quantities: tuple[Tensor, Tensor]) -> Tensor:
        b, t, _ = h.shape
        numbers = self.quantity_features(quantities, b).to(h.dtype)[:, None].expand(b, t, -1)  # (B, T, Q)
        x = torch.cat([self.state(h), self.progress(mu).to(h.dtype), numbers], dim=-1)
        return self.mlp(x).squeeze(-1)  # (B, T)


LENGTH_UNIT = 10.0  # steps per unit of the length read-out: 1 m of full-speed driving
LENGTH_INIT = 1.5  # the read-out's initial bias: a plan of 15 steps


class LengthStopHead(nn.Module):
    """(B, T, d) decoder states -> (B, T) running logits ``step(h_t) + slope * (L - t - 1/2)``.

    ``L`` (B,) is ``LENGTH_UNIT * linear(mean_t h_t)`` steps; ``slope`` is learnt, positive,
    and starts at one logit per step. Computed in float32 under autocast, so that a length
    of 30 steps is not rounded to bfloat16's eighth of a step.
    """

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.step = nn.Linear(dim, 1)
        self.length = nn.Linear(dim, 1)
        nn.init.constant_(self.length.bias, LENGTH_INIT)
        self.log_slope = nn.Parameter(torch.zeros(()))

    def steps(self, h: Tensor) -> Tensor:
        """(B, T, d) -> (B,) the plan's length in steps."""
        return LENGTH_UNIT * self.length(h.mean(dim=1)).squeeze(-1)

    def forward(self, h: Tensor, mu: Tensor | None = None, quantities: tuple[Tensor, Tensor] | None = None) -> Tensor:
        with torch.autocast(device_type=h.device.type, enabled=False):
            h = h.float()
            t = torch.arange(h.shape[1], device=h.device, dtype=h.dtype)  # (T,)
            to_go = self.steps(h)[:, None] - t[None, :] - 0.5  # (B, T) steps left after step t's middle
            return self.step(h).squeeze(-1) + self.log_slope.exp() * to_go


class CountingStopHead(nn.Module):
    """(B, T, d) decoder states -> (B, T) running logits ``slope * (L_t - t - 1/2)``.

    ``L_t = LENGTH_UNIT * (w.h_t + b)`` is the task's length in steps as step t's own state
    reads it; ``b`` starts at ``LENGTH_INIT`` and ``slope`` is learnt, positive, starting at
    one logit per step. It is the linear head with the step's index subtracted, in units
    where one step is one logit. Computed in float32 under autocast.
    """

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.length = nn.Linear(dim, 1)
        nn.init.constant_(self.length.bias, LENGTH_INIT)
        self.log_slope = nn.Parameter(torch.zeros(()))

    def forward(self, h: Tensor, mu: Tensor | None = None, quantities: tuple[Tensor, Tensor] | None = None) -> Tensor:
        with torch.autocast(device_type=h.device.type, enabled=False):
            t = torch.arange(h.shape[1], device=h.device, dtype=torch.float32)  # (T,)
            length = LENGTH_UNIT * self.length(h.float()).squeeze(-1)  # (B, T) steps
            return self.log_slope.exp() * (length - t - 0.5)


def build_stop_head(
    dim: int,
    *,
    enabled: bool,
    progress: bool,
    dt: float,
    v_max: float,
    w_max: float,
    max_numerals: int,
    length: bool = False,
    count: bool = False,
) -> nn.Module | None:
    """The decoder's stop head: None, ``LinearStopHead``, ``ProgressStopHead``, ``LengthStopHead``
    or ``CountingStopHead``."""
    if not enabled:
        return None
    if length:
        return LengthStopHead(dim)
    if count:
        return CountingStopHead(dim)
    if not progress:
        return LinearStopHead(dim)
    return ProgressStopHead(
        dim, metres_per_step=v_max * dt, right_angles_per_step=w_max * dt / (math.pi / 2), max_numerals=max_numerals
    )

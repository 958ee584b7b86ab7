"""The two competing losses: volume (mean delta) and feasibility (mean hinge of the margin)."""

from __future__ import annotations

import torch

from pcbf_verify.barrier import NeuralBarrier


def volume_loss(
    barrier: NeuralBarrier, x: torch.Tensor, h: torch.Tensor | None = None, clamp: float | None = None, leak: float = 0.01,
    units: str = "delta",
):
    """L_vol = mean delta_theta(x_i); with ``clamp``, mean of min(delta, h + clamp) + leak * max(0, delta - h - clamp).

    The clamped form stops charging in full for delta far above h (points well outside
    C, where its size does not matter) while still charging every point that C loses.
    The small ``leak`` keeps a gradient there: with a hard clamp a C that has become
    empty with delta > h + clamp everywhere gets no gradient at all and never grows
    back (measured: boundary sampling on the double integrator ended with C empty).
    """
    if units == "network":
        m = barrier.network(x).abs()
        if clamp is not None and h is not None:
            cap = torch.sqrt(torch.clamp(h + clamp, min=0.0))
            m = torch.minimum(m, cap) + leak * torch.relu(m - cap)
        return m.mean()
    delta = barrier.delta(x)
    if clamp is not None and h is not None:
        cap = h + clamp
        delta = torch.minimum(delta, cap) + leak * torch.relu(delta - cap)
    return delta.mean()


def feasibility_terms(
    barrier: NeuralBarrier, x: torch.Tensor, values: dict, margin: float, band: float = 0.0, exit_weight: float = 0.0,
    vertices: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-point feasibility loss, the mask of points counted, and c.

    The loss is max(0, margin - c(x)) on points with h_theta >= -band, plus, with
    ``exit_weight``, w * max(0, sqrt(h + band) - |MLP(x)|) at the violating ones.  A
    violating point is fixed either by raising c or by leaving C; the second term
    pushes it out directly, so the boundary of C moves in where the condition fails
    instead of waiting for the hinge alone to reshape the gradient field.

    The exit term is written in the network's own units: h_theta + band >= 0 is
    |MLP| <= sqrt(h + band), the same set, but the gradient of |MLP| does not vanish
    where MLP is near 0 (the gradient of h_theta = h - MLP^2 does, as 2 MLP grad MLP),
    which is exactly where C still coincides with S and violating points sit on
    S's boundary (measured on the pendulum: a training run could not push them out
    and collapsed C instead).

    ``vertices`` replaces the input polytope's vertices in c (the trainer's homotopy on the input bounds).
    """
    c, h_theta = barrier.condition_torch(x, values, create_graph=True, vertices=vertices)
    counted = (h_theta >= -band).detach()
    violating = (counted & (c < margin)).detach()
    hinge = torch.relu(margin - c) * counted
    if exit_weight > 0 and bool(violating.any()):
        idx = torch.nonzero(violating).squeeze(1)
        reach = torch.sqrt(torch.clamp(values["h"][idx] + band, min=0.0))
        push = exit_weight * torch.relu(reach - barrier.network(x[idx]).abs())
        hinge = hinge.index_add(0, idx, push)
    return hinge, counted, c


def required_loss(barrier: NeuralBarrier, x: torch.Tensor, h: torch.Tensor, share: float) -> torch.Tensor:
    """max(0, delta - (1 - share) h) over samples of the system's required states, averaged over those that violate it.

    Zero exactly where h_theta >= share * h, so the required states sit inside C with a margin that scales with
    h (dimensionless, and never asking for more than S gives: h_theta <= h always).  Averaged over the violating
    samples, not all of them: the requirement holds at every required state, so a few samples leaving must weigh
    as much as many (measured on the quadrotor's loop: with the plain mean its fine-tunes let 2.5 % of the start
    region and 24 % of the goal's cube leave C, docs/training.md).
    """
    hinge = torch.relu(barrier.delta(x) - (1.0 - share) * h)
    return hinge.sum() / max(int((hinge > 0).sum()), 1)

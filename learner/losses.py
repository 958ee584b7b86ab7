"""The two competing losses: volume (mean delta) and feasibility (mean hinge of the margin)."""

from __future__ import annotations

import torch

from pcbf_verify.barrier import NeuralBarrier


def volume_loss(barrier: NeuralBarrier, x: torch.Tensor) -> torch.Tensor:
    """L_vol = mean delta_theta(x_i)."""
    return barrier.delta(x).mean()


def feasibility_terms(
    barrier: NeuralBarrier, x: torch.Tensor, values: dict, margin: float, band: float = 0.0
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-point hinge max(0, margin - c(x)), the mask of points counted, and c.

    Points count when h_theta >= -band: a thin band outside C keeps the condition
    valid on a neighbourhood of C, which the interval proof needs at the boundary.
    """
    c, h_theta = barrier.condition_torch(x, values, create_graph=True)
    counted = (h_theta >= -band).detach()
    hinge = torch.relu(margin - c) * counted
    return hinge, counted, c


def feasibility_loss(barrier: NeuralBarrier, x: torch.Tensor, values: dict, margin: float, band: float = 0.0):
    """L_feas = mean over the samples of max(0, margin - c(x_i)); points outside C add zero."""
    hinge, _, _ = feasibility_terms(barrier, x, values, margin, band)
    return hinge.mean() if len(hinge) else hinge.sum()

"""A linear probe that tells how much of an agent's type leaks into what the forward model's decoder sees besides z.

It is trained on the side: on detached inputs, with its own optimiser, one step per forward-model update, so it
never changes the model it measures. Its accuracy is measured on each new batch before the step that learns from it
(so it is an estimate on data the probe has not been fitted to). At the chance level (the share of the most common
type among the agents it is shown) the decoder's other inputs carry no linearly readable type; well above it, the
decoder can learn the type without z (the leaky model of issue 27).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F  # noqa: N812 - the torch convention
from torch import nn

__all__ = ["ProbeResult", "TypeProbe"]


@dataclass(frozen=True)
class ProbeResult:
    accuracy: float
    """Share of the agents whose type the probe found, before its step on them."""
    chance: float
    """Share of the most common type among those agents: what a probe that learned nothing gets."""


class TypeProbe(nn.Module):
    """Logistic regression from the decoder's non-z input (context) to the type. Zero-initialised: it draws no
    random numbers, so adding it changes nothing else in a run."""

    def __init__(self, context_size: int, n_types: int) -> None:
        super().__init__()
        self.n_types = n_types
        self.linear = nn.Linear(context_size, n_types)
        nn.init.zeros_(self.linear.weight)
        nn.init.zeros_(self.linear.bias)

    def forward(self, context: torch.Tensor) -> torch.Tensor:
        logits: torch.Tensor = self.linear(context)
        return logits

    def fit_step(self, context: torch.Tensor, labels: torch.Tensor, optimizer: torch.optim.Optimizer) -> ProbeResult:
        """Accuracy on (context (V, C), labels (V,)) and one optimiser step on their cross-entropy."""
        if labels.numel() == 0:
            return ProbeResult(float("nan"), float("nan"))
        seen = context.detach()
        logits = self(seen)
        accuracy = float((logits.detach().argmax(dim=-1) == labels).float().mean())
        chance = float(torch.bincount(labels, minlength=self.n_types).max()) / labels.numel()
        optimizer.zero_grad()
        F.cross_entropy(logits, labels).backward()  # type: ignore[no-untyped-call]
        optimizer.step()
        return ProbeResult(accuracy, chance)

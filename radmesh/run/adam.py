"""A tiny Adam whose per-element state can be carried through a remesh.

The moments live as plain ``(V,6)`` tensors next to the parameter, so a remesh can interpolate them
like any other per-vertex attribute, and the step count survives (the official code keeps it across
a remesh too; docs/method.md, "The optimizer"). The update is
exactly torch's Adam (no weight decay, no amsgrad)::

    m ← β1·m + (1−β1)·g
    v ← β2·v + (1−β2)·g²
    q ← q − lr · (m / (1−β1ᵗ)) / (√(v / (1−β2ᵗ)) + ε)

Example
-------
>>> import torch
>>> q = torch.zeros(4, 6, requires_grad=True)
>>> opt = Adam(q, lr=0.1)
>>> q.grad = torch.ones(4, 6); opt.step()
>>> round(float(q[0, 0]), 6)
-0.1
"""

from __future__ import annotations

import torch


class Adam:
    """Adam on one parameter tensor ``param`` (any shape), with explicit, carriable state."""

    def __init__(self, param: torch.Tensor, lr: float, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-8, *, exp_avg: torch.Tensor | None = None,
                 exp_avg_sq: torch.Tensor | None = None, step: int = 0) -> None:
        self.param = param
        self.lr = float(lr)
        self.betas = (float(betas[0]), float(betas[1]))
        self.eps = float(eps)
        self.step_count = int(step)
        z = torch.zeros_like(param, memory_format=torch.contiguous_format).detach()
        self.exp_avg = z.clone() if exp_avg is None else exp_avg.to(z).clone()
        self.exp_avg_sq = z.clone() if exp_avg_sq is None else exp_avg_sq.to(z).clamp_min(0).clone()
        if self.exp_avg.shape != param.shape or self.exp_avg_sq.shape != param.shape:
            raise ValueError(f"Adam state shapes {tuple(self.exp_avg.shape)}/{tuple(self.exp_avg_sq.shape)} "
                             f"do not match the parameter {tuple(param.shape)}")

    def zero_grad(self) -> None:
        self.param.grad = None

    def sanitize_grad(self) -> torch.Tensor:
        """Zero non-finite gradient entries in place; return how many there were, as a 0-dim
        int64 tensor on the gradient's device (reading it is the caller's choice: nothing here
        waits for the device)."""
        g = self.param.grad
        if g is None:
            return torch.zeros((), dtype=torch.int64, device=self.param.device)
        bad = ~torch.isfinite(g)
        g.masked_fill_(bad, 0.0)
        return bad.sum()

    @torch.no_grad()
    def step(self) -> None:
        g = self.param.grad
        if g is None:
            return
        b1, b2 = self.betas
        self.step_count += 1
        t = self.step_count
        self.exp_avg.mul_(b1).add_(g, alpha=1 - b1)
        self.exp_avg_sq.mul_(b2).addcmul_(g, g, value=1 - b2)
        bc1 = 1 - b1 ** t
        bc2 = 1 - b2 ** t
        denom = (self.exp_avg_sq / bc2).sqrt_().add_(self.eps)
        self.param.addcdiv_(self.exp_avg, denom, value=-self.lr / bc1)

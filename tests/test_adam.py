"""The carriable Adam matches torch.optim.Adam and resumes from carried state."""

import torch

from radmesh.run.adam import Adam


def test_matches_torch_adam():
    torch.manual_seed(0)
    a = torch.randn(7, 6, requires_grad=True)
    b = a.detach().clone().requires_grad_(True)
    ours, ref = Adam(a, 0.01, (0.95, 0.999)), torch.optim.Adam([b], lr=0.01, betas=(0.95, 0.999))
    for _ in range(6):
        g = torch.randn(7, 6)
        a.grad, b.grad = g.clone(), g.clone()
        ours.step()
        ref.step()
    assert torch.allclose(a, b, atol=2e-6, rtol=0)
    st = ref.state[b]
    assert torch.allclose(ours.exp_avg, st["exp_avg"]) and torch.allclose(ours.exp_avg_sq, st["exp_avg_sq"])
    assert ours.step_count == int(st["step"]) == 6


def test_carried_state_continues_identically():
    torch.manual_seed(1)
    p = torch.randn(4, 6, requires_grad=True)
    full = Adam(p, 0.05)
    grads = [torch.randn(4, 6) for _ in range(5)]
    for g in grads[:3]:
        p.grad = g.clone(); full.step()
    p2 = p.detach().clone().requires_grad_(True)
    carried = Adam(p2, 0.05, exp_avg=full.exp_avg, exp_avg_sq=full.exp_avg_sq, step=full.step_count)
    for g in grads[3:]:
        p.grad = g.clone(); full.step()
        p2.grad = g.clone(); carried.step()
    assert torch.equal(p, p2)


def test_sanitize_counts_and_zeroes_nan():
    p = torch.zeros(3, 6, requires_grad=True)
    opt = Adam(p, 0.1)
    g = torch.ones(3, 6)
    g[0, 0] = float("nan"); g[2, 5] = float("inf")
    p.grad = g
    assert opt.sanitize_grad() == 2
    assert torch.isfinite(p.grad).all() and p.grad[0, 0] == 0

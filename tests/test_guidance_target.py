"""Target guidance with the real renderer: image + silhouette L1 against a rendered reference mesh."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from radmesh.errors import ConfigError, MeshError
from radmesh.guidance import make_guidance
from radmesh.mesh import Mesh, normalize, save_mesh
from radmesh.render import render_views, sample_cameras


def _sphere(sub: int = 2):
    s = trimesh.creation.icosphere(subdivisions=sub, radius=0.8)
    return np.asarray(s.vertices, np.float64), np.asarray(s.faces, np.int64)


def _bumped(V):
    d = V / np.linalg.norm(V, axis=1, keepdims=True)
    bump = 1.0 + 0.35 * np.exp(-((d - np.array([0.0, 1.0, 0.0])) ** 2).sum(1) / 0.3)
    return V * bump[:, None]


def test_target_loss_values_and_silhouette_weight():
    V, F = _sphere(1)
    Vt = _bumped(V)
    cams = sample_cameras(2, generator=torch.Generator().manual_seed(0))
    guid = make_guidance("target", target=(Vt, F), silhouette_weight=2.5, device="cpu",
                         prompt="ignored", guidance_scale=7)  # text options are ignored for target
    img, alpha = render_views(V, F, cams, resolution=32, return_alpha=True)
    ref, ref_a = render_views(Vt, F, cams, resolution=32, return_alpha=True)
    loss = guid.loss(img, epoch=1, cameras=cams, alpha=alpha)
    l1 = (img - ref).abs().mean().item()
    sil = (alpha - ref_a).abs().mean().item()
    assert l1 > 1e-3 and sil > 1e-3
    assert guid.last_terms["l1"] == pytest.approx(l1, rel=1e-6)
    assert guid.last_terms["silhouette"] == pytest.approx(2.5 * sil, rel=1e-6)
    assert loss.item() == pytest.approx(l1 + 2.5 * sil, rel=1e-6)
    # without alpha only the image term; the reference itself scores 0
    assert guid.loss(img, epoch=1, cameras=cams).item() == pytest.approx(l1, rel=1e-6)
    assert guid.loss(ref, epoch=1, cameras=cams, alpha=ref_a).item() == 0.0


def test_target_drives_sphere_to_bumped_sphere():
    V, F = _sphere(2)
    Vt = _bumped(V)
    guid = make_guidance("target", target=Mesh(Vt, F), device="cpu")
    base = torch.tensor(V, dtype=torch.float32)
    off = torch.zeros_like(base, requires_grad=True)
    opt = torch.optim.Adam([off], lr=0.01)
    gen = torch.Generator().manual_seed(0)
    losses = []
    for _ in range(50):
        cams = sample_cameras(4, generator=gen)
        img, alpha = render_views(base + off, F, cams, resolution=48, return_alpha=True)
        loss = guid.loss(img, epoch=1, cameras=cams, alpha=alpha)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    first, last = np.mean(losses[:5]), np.mean(losses[-5:])
    assert last < 0.6 * first, (first, last)
    # the bump grows: the top of the mesh moves most of the way from 0.8 toward the target's 1.08
    top0, top_t = V[:, 1].max(), Vt[:, 1].max()
    top1 = (base + off).detach().numpy()[:, 1].max()
    assert top1 - top0 > 0.5 * (top_t - top0), (top0, top1, top_t)


def test_target_attach_normalization_and_inputs(tmp_path):
    V, F = _sphere(1)
    Vuser = V * 30.0 + np.array([5.0, -2.0, 7.0])  # the scan in the user's units
    path = tmp_path / "scan.obj"
    save_mesh(path, Mesh(Vuser, F))
    guid = make_guidance("target", target=str(path), device="cpu")
    _, nz = normalize(Vuser)
    guid.attach(nz)
    guid.attach(nz)  # idempotent: the run calls it after every remesh
    assert np.allclose(guid.vertices, nz.apply(Vuser), atol=1e-9)

    class InverseOnly:  # an affine map offering only inverse() is inverted numerically
        def inverse(self, X):
            return nz.inverse(X)

    guid.attach(InverseOnly())
    assert np.allclose(guid.vertices, nz.apply(Vuser), atol=1e-9)
    with pytest.raises(ConfigError, match="target"):
        make_guidance("target")
    with pytest.raises(MeshError, match="faces"):
        make_guidance("target", target=(V, F + 1000))
    with pytest.raises(ConfigError, match="silhouette_weight"):
        make_guidance("target", target=(V, F), silhouette_weight=-1)
    with pytest.raises(ConfigError, match="cameras"):
        guid.loss(torch.rand(1, 3, 8, 8), epoch=1)

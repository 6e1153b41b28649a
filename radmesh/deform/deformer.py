"""The differentiable deformer: q (V,6) → deformed vertices (V,3) by one Procrustes local step
and one pinned, prefactored ARAP global solve; whole components without a pin keep their
area-weighted centroid instead of a pinned vertex."""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
import torch
from scipy.sparse.csgraph import connected_components as _cc

from radmesh.deform._setup_kernels import (face_geometry, free_corners, vertex_covariances,
                                           vertex_sum, voronoi_areas)
from radmesh.deform.procrustes import procrustes_rotations, procrustes_svd
from radmesh.deform.rhs import transform_rhs
from radmesh.deform.scale_clamp import ScaleClamp
from radmesh.deform.solver import SPDSolver, SymmetricSolve
from radmesh.errors import ConfigError, MeshError
from radmesh.mesh._arrays import as_faces, as_vertices, format_indices
from radmesh.selection import selection_mask

ROTATIONS = ("official", "textbook")
REST_TOL = 1e-6


class Deformer:
    """Builds the per-base-mesh operators once; ``deformer(q)`` is then cheap and differentiable.

    The quantity q (V,6) holds a target direction (columns 0..2, normalised inside) and a
    per-world-axis scale (3..5). Per selected vertex i: R_i = Procrustes rotation from the rest
    spokes-and-rims covariance plus the normal term λ·A_i·n_i·t_iᵀ; M_i = diag(clamp(s_i))·R_i;
    unselected vertices have M = I. The global step solves L·x = b(M) (spokes-and-rims RHS with
    face-averaged M, cot weights) with every unselected vertex hard-pinned (rows/columns removed):
    pinned vertices are the base vertices bit for bit, and a component with a pin gets no other
    constraint. Internally float64; the output has ``dtype``.

    Global components. A connected component with no pinned vertex (every vertex selected, as in
    a whole-mesh run) leaves L singular by a translation. No surface point is frozen for it: its
    lowest-index vertex (``anchors``) is left out of the factorization, and the solved
    displacement is then translated so that the component's area-weighted mean displacement is
    zero, Σ_i w_i·(x_i − v_i) = 0 with w_i the base mesh's barycentric vertex areas (one third of
    the incident faces' areas) normalised to sum 1 (``centroid_weights``). Σ_i w_i·v_i is the
    base surface's area-weighted centroid, so that centroid *stays put* through every solve: the
    shape deforms about it and cannot drift away from the cameras, which look at the origin.
    Because a pinned solve of a consistent singular system is exact up to a translation, this is
    the solution of L·x = b with the centroid constraint (a bordered system), and the gradient
    is the adjoint of both steps (the solve's backward reuses the factor; the translation is a
    linear projection that autograd carries). After a remesh the new base mesh's centroid is the
    reference, so across remeshes the centroid follows the shape by at most the change of area
    weighting. Components with a pin (local edits) are untouched by this: the output there is
    bit-identical to a plain pinned solve.

    Parameters
    ----------
    vertices : (V,3) float array or tensor, the base (source) mesh.
    faces : (F,3) int array or tensor.
    selection : (V,) bool mask (True = deformable), or None for the whole mesh.
    lam : float, the normal-term weight λ (8 in the paper).
    scale_clamp : ScaleClamp (default: the local preset).
    rotation : ``"official"`` (negative weights, U·diag(−1,−1,1)·Vᵀ, no reflection fix; vertices
        whose rest rotation is not I use the axis–angle rotation) or ``"textbook"``.
    device : torch device for inputs/outputs ("cpu", "cuda", ...).
    dtype : output dtype (float32 default; float64 for gradcheck).
    solver : ``"auto"`` | ``"qdldl"`` | ``"cholespy"`` | ``"scipy"`` (see :class:`SPDSolver`: auto is
        qdldl on CPU up to 15000 free vertices — the fastest set-up — else cholespy, whose solves
        are 2-3× faster on large systems, at about 2× the factor time).

    Attributes
    ----------
    base_vertices : (V,3) tensor (dtype, device); selection, pinned (hard pins: unselected or
    unreferenced), free (= ~pinned), anchors (gauge vertices of pin-free components; they move) :
    (V,) bool numpy; centroid_weights : (V,) float64 numpy (0 outside pin-free components);
    rest_normals : (V,3) tensor; rest_guarded : (V,) bool numpy (axis–angle at rest);
    solver_backend : str; n_components : int.

    Raises
    ------
    MeshError for degenerate faces or edges shared by more than two faces (indices listed);
    SelectionError for a malformed selection; ConfigError for bad parameters.

    Example
    -------
    >>> d = Deformer(V, F, sel)                       # doctest: +SKIP
    >>> q = d.initial_quantity().requires_grad_()     # doctest: +SKIP
    >>> X = d(q); X.sum().backward()                  # doctest: +SKIP
    """

    def __init__(self, vertices, faces, selection=None, *, lam: float = 8.0,
                 scale_clamp: ScaleClamp | None = None, rotation: str = "official",
                 device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32,
                 solver: str = "auto") -> None:
        if rotation not in ROTATIONS:
            raise ConfigError(f"rotation must be one of {ROTATIONS}, got {rotation!r}")
        if not isinstance(lam, (int, float)) or not math.isfinite(lam) or lam <= 0:
            raise ConfigError(f"lam must be a positive finite number, got {lam!r}")
        if dtype not in (torch.float32, torch.float64):
            raise ConfigError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
        self.scale_clamp = ScaleClamp() if scale_clamp is None else ScaleClamp.from_config(scale_clamp)
        self.rotation = rotation
        self.lam = float(lam)
        self.device = torch.device(device)
        self.dtype = dtype
        V = as_vertices(vertices, "vertices")
        F = as_faces(faces, len(V), "faces")
        n, m = len(V), len(F)
        if m == 0:
            raise MeshError("cannot build a deformer for a mesh without faces")
        self.n_vertices, self.n_faces = n, m
        sel = selection_mask(selection, n)

        # ---- per-face geometry: edge k is opposite corner k ----
        d, l2, cr, area = face_geometry(V, F)       # (m,3,3) edge vectors, (v1-v0) x (v2-v0)
        diag2 = float(((V.max(0) - V.min(0)) ** 2).sum())
        bad = np.flatnonzero(area <= 1e-12 * diag2)
        if len(bad):
            raise MeshError(f"{len(bad)} degenerate (zero-area) face(s): {format_indices(bad)}; "
                            f"remove or remesh them before deforming")
        # cot of the angle at corner k (opposite edge k) = (l_a² + l_b² − l_k²) / (4A)
        cot = (l2.sum(1, keepdims=True) - 2.0 * l2) / (4.0 * area[:, None])
        # ---- unique edges, full cot weights ω = cot α + cot β, faces per edge ----
        ea = F[:, [1, 2, 0]].reshape(-1)
        eb = F[:, [2, 0, 1]].reshape(-1)
        key = np.minimum(ea, eb) * n + np.maximum(ea, eb)
        ukey, inv, nf = np.unique(key, return_inverse=True, return_counts=True)
        inv = inv.reshape(-1)
        if nf.max() > 2:
            e = ukey[nf > 2]
            shown = ", ".join(f"({a}, {b})" for a, b in zip((e // n)[:20], (e % n)[:20]))
            raise MeshError(f"non-manifold mesh: {len(e)} edge(s) are shared by more than two "
                            f"faces: {shown}")
        omega = np.bincount(inv, weights=cot.reshape(-1), minlength=len(ukey))
        ua, ub = ukey // n, ukey % n
        omega_he = omega[inv].reshape(m, 3)
        kappa = (omega_he / nf[inv].reshape(m, 3)) / 3.0

        # ---- pins: unselected + unreferenced; a gauge for every component without a pin ----
        referenced = np.zeros(n, dtype=bool)
        referenced[F.reshape(-1)] = True
        pinned = ~sel | ~referenced
        adj = sp.coo_matrix((np.ones(len(ua), dtype=np.int8), (ua, ub)), shape=(n, n))
        ncomp, labels = _cc(adj.tocsr(), directed=False)
        has_pin = np.zeros(ncomp, dtype=bool)
        has_pin[labels[pinned]] = True
        # A component without a pin leaves L singular by its translations. Its lowest-index vertex
        # is dropped from the factorization (the "anchor"), and the solve is then translated so
        # that the component's area-weighted centroid stays where the base mesh has it, so the
        # anchor moves like every other vertex.
        anchor = np.zeros(n, dtype=bool)
        if not has_pin.all():
            first = np.full(ncomp, n, dtype=np.int64)
            np.minimum.at(first, labels, np.arange(n))
            anchor[first[~has_pin]] = True
        free = ~pinned
        unknown = free & ~anchor
        self.n_components = int(ncomp)
        self.selection = sel
        self.pinned = pinned
        self.free = free
        self.anchors = anchor
        free_idx = np.flatnonzero(unknown)
        fmap = np.full(n, -1, dtype=np.int64)
        fmap[free_idx] = np.arange(len(free_idx))
        nfree = len(free_idx)

        # ---- L_ff (positive definite after pinning) ----
        self._solver = None
        if nfree:
            diag = np.bincount(ua, weights=omega, minlength=n) + np.bincount(ub, weights=omega,
                                                                             minlength=n)
            keep = unknown[ua] & unknown[ub]
            ra, rb, w = fmap[ua[keep]], fmap[ub[keep]], -omega[keep]
            rows = np.concatenate([ra, rb, np.arange(nfree)])
            cols = np.concatenate([rb, ra, np.arange(nfree)])
            vals = np.concatenate([w, w, diag[free_idx]])
            Lff = sp.csr_matrix((vals, (rows, cols)), shape=(nfree, nfree))
            self._solver = SPDSolver(Lff, self.device, solver)
        self.solver_backend = None if self._solver is None else self._solver.backend

        # ---- normals, Voronoi areas ----
        Nrm = vertex_sum(F, cr, n)                                    # area-weighted normals
        nn = np.linalg.norm(Nrm, axis=1, keepdims=True)
        has_normal = nn[:, 0] > 0
        Nrm = np.where(has_normal[:, None], Nrm / np.where(nn > 0, nn, 1.0), [0.0, 1.0, 0.0])
        active = sel & referenced & has_normal
        act_idx = np.flatnonzero(active)
        amap = np.full(n + 1, len(act_idx), dtype=np.int64)            # pad index → ΔM = 0
        amap[act_idx] = np.arange(len(act_idx))
        self.active = active
        self._n_active = len(act_idx)

        f64 = dict(dtype=torch.float64, device=self.device)
        self._base64 = torch.as_tensor(V, **f64)
        self.base_vertices = self._base64.to(dtype)
        self.faces = torch.as_tensor(F, device=self.device)
        self.rest_normals = torch.as_tensor(Nrm, **f64).to(dtype)
        self._free_idx_t = torch.as_tensor(free_idx, device=self.device)
        # ---- centroid gauge of the pin-free components: barycentric vertex areas, summing to 1
        # per component (Σ_i w_i·x_i is the surface's area-weighted centroid) ----
        gauge = ~has_pin[labels] & referenced
        self.centroid_weights = np.zeros(n)
        self._gauge = None
        if gauge.any():
            mass = vertex_sum(F, area[:, None], n)[:, 0]
            comp_mass = np.bincount(labels, weights=np.where(gauge, mass, 0.0), minlength=ncomp)
            g_idx = np.flatnonzero(gauge)
            w = mass[g_idx] / comp_mass[labels[g_idx]]
            self.centroid_weights[g_idx] = w
            _, g_lab = np.unique(labels[g_idx], return_inverse=True)
            # positions of the gauge vertices among the moved rows (free_idx, then anchors)
            moved = np.concatenate([free_idx, np.flatnonzero(anchor)])
            pos = np.full(n, -1, dtype=np.int64)
            pos[moved] = np.arange(len(moved))
            self._moved_idx_t = torch.as_tensor(moved, device=self.device)
            self._gauge = (torch.as_tensor(pos[g_idx], device=self.device),
                           torch.as_tensor(g_lab.reshape(-1), device=self.device),
                           torch.as_tensor(w, **f64)[:, None], int(g_lab.max()) + 1,
                           int(anchor.sum()))
            self._vmoved = self._base64[self._moved_idx_t]
        self._act_idx_t = torch.as_tensor(act_idx, device=self.device)
        self._vfree = self._base64[self._free_idx_t]

        # ---- local step constants for the active vertices ----
        if len(act_idx):
            Amass = voronoi_areas(F, l2, cot, area, n)                  # igl's VORONOI mass
            sign = -1.0 if rotation == "official" else 1.0
            E = vertex_covariances(F, d, omega_he, amap, len(act_idx), sign)  # Σ_f Σ_k ω_k d_k d_kᵀ
            c = self.lam * Amass[act_idx, None] * Nrm[act_idx]
            self._E = torch.as_tensor(E, dtype=torch.float64)           # CPU copy for numba
            self._c = torch.as_tensor(c, dtype=torch.float64)
            self._n_act = torch.as_tensor(Nrm[act_idx], **f64)
            if self.device.type != "cpu":
                self._E, self._c = self._E.to(self.device), self._c.to(self.device)
            # rest guard: R(t = n) must be I, else use axis–angle for that vertex
            # warm start: a tangent frame (t1, t2, n); the rest covariance is nearly diagonal in it
            na = Nrm[act_idx]
            helper = np.where(np.abs(na[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
            t1 = np.cross(na, helper)
            t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
            frame = torch.as_tensor(np.stack([t1, np.cross(na, t1), na], axis=2))
            R_rest, _, V_rest, _, deg = procrustes_svd(
                self._E, self._c, self._n_act, rotation == "official",
                frame if self.device.type == "cpu" else None)
            self._warm = V_rest.contiguous() if self.device.type == "cpu" else None
            err = (R_rest - torch.eye(3, dtype=torch.float64, device=R_rest.device)).abs()
            guard = (err.reshape(-1, 9).amax(1) > REST_TOL) | deg
            self._guard = guard.to(self.device)
        else:
            self._guard = torch.zeros(0, dtype=torch.bool, device=self.device)
            self._warm = None
        self.rest_guarded = np.zeros(n, dtype=bool)
        self.rest_guarded[act_idx] = self._guard.cpu().numpy()

        # ---- global step RHS constants: corners at free vertices ----
        # corner k of face f (vertex a): g = κ_ab (v_a − v_b) + κ_ca (v_a − v_c), where edge ab is
        # opposite corner k+2 and edge ca opposite corner k+1
        if nfree:
            fa, cfc, cg, crow = free_corners(F, unknown, fmap, amap, kappa, d)
            self._face_act = torch.as_tensor(fa, device=self.device)   # (Fa,3)
            self._corner_face = torch.as_tensor(cfc, device=self.device)
            self._corner_g = torch.as_tensor(cg, **f64)                # (C,3)
            self._corner_row = torch.as_tensor(crow, device=self.device)
        self._nfree = nfree
        self._eye = torch.eye(3, **f64)

    # ------------------------------------------------------------------
    def initial_quantity(self) -> torch.Tensor:
        """q at rest: (V,6) with unit area-weighted normals in columns 0..2 (vertices touching no
        face get (0,1,0)) and ones in 3..5; ``dtype`` on ``device``."""
        return torch.cat([self.rest_normals.clone(),
                          torch.ones(self.n_vertices, 3, dtype=self.dtype, device=self.device)], 1)

    def _check_q(self, q: torch.Tensor) -> torch.Tensor:
        if not isinstance(q, torch.Tensor):
            q = torch.as_tensor(np.asarray(q), device=self.device)
        if q.shape != (self.n_vertices, 6):
            raise ConfigError(f"q must have shape ({self.n_vertices}, 6), got {tuple(q.shape)}")
        return q.to(device=self.device, dtype=torch.float64)

    def _active_rotations_scales(self, q64: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        qa = q64[self._act_idx_t]
        t = qa[:, :3] / torch.linalg.norm(qa[:, :3], dim=1, keepdim=True).clamp_min(1e-12)
        R = procrustes_rotations(self._E, self._c, t, self._n_act,
                                 official=self.rotation == "official",
                                 always_axis_angle=self._guard, warm_start=self._warm)
        return R, self.scale_clamp(qa[:, 3:])

    def rotations(self, q: torch.Tensor) -> torch.Tensor:
        """Per-vertex rotations R (V,3,3) (``dtype``); identity where not deformable."""
        q64 = self._check_q(q)
        out = self._eye.expand(self.n_vertices, 3, 3).clone()
        if self._n_active:
            R, _ = self._active_rotations_scales(q64)
            out = out.index_copy(0, self._act_idx_t, R)
        return out.to(self.dtype)

    def scales(self, q: torch.Tensor) -> torch.Tensor:
        """Clamped per-axis scales (V,3) (``dtype``); ones where not deformable."""
        q64 = self._check_q(q)
        out = torch.ones(self.n_vertices, 3, dtype=torch.float64, device=self.device)
        if self._n_active:
            out = out.index_copy(0, self._act_idx_t, self.scale_clamp(q64[self._act_idx_t, 3:]))
        return out.to(self.dtype)

    def transforms(self, q: torch.Tensor) -> torch.Tensor:
        """M = diag(s)·R per vertex, (V,3,3) (``dtype``); identity where not deformable."""
        return self.scales(q)[:, :, None] * self.rotations(q)

    def __call__(self, q) -> torch.Tensor:
        """Deformed vertices (V,3) (``dtype`` on ``device``), differentiable in q. Pinned
        vertices are the base vertices bit for bit."""
        q64 = self._check_q(q)
        if self._nfree == 0 or self._n_active == 0:
            return self.base_vertices + 0.0 * q[:, :3].to(self.dtype).sum() if \
                isinstance(q, torch.Tensor) and q.requires_grad else self.base_vertices.clone()
        R, s = self._active_rotations_scales(q64)
        b = transform_rhs(R, s, self._face_act, self._corner_face, self._corner_g,
                          self._corner_row, self._nfree)
        delta = SymmetricSolve.apply(b, self._solver)
        if self._gauge is None:
            x_free = (self._vfree + delta).to(self.dtype)
            return self.base_vertices.index_copy(0, self._free_idx_t, x_free)
        # anchors get zero displacement from the solve; then each pin-free component is translated
        # by minus its area-weighted mean displacement (autograd carries that projection backward)
        pos, lab, w, n_gauge, n_anchor = self._gauge
        delta = torch.cat([delta, delta.new_zeros(n_anchor, 3)])
        mean = delta.new_zeros(n_gauge, 3).index_add(0, lab, w * delta[pos])
        delta = delta.index_add(0, pos, -mean[lab])
        return self.base_vertices.index_copy(0, self._moved_idx_t, (self._vmoved + delta).to(self.dtype))

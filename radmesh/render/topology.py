"""Silhouette-edge topology for :func:`radmesh.render.antialias`.

``topology_hash(tri)`` records, for every triangle edge, the far vertex of the triangle on the
other side. The antialias pass uses it to decide which edges are silhouettes in a view. The
structure is keyed by a content fingerprint of ``tri``: :func:`antialias` refuses a hash built for
different triangles, so a stale hash after a remesh cannot be used silently.
"""

from __future__ import annotations

import hashlib
import weakref
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from radmesh.errors import RenderError

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def tri_fingerprint(tri: ArrayLike) -> str:
    """Content fingerprint of a triangle array (any integer dtype, numpy or torch).

    Returns a hex string that changes when any index, the face count or the order changes.
    Example: ``tri_fingerprint(np.array([[0, 1, 2]]))`` → ``'3x1:…'``.
    """
    t = as_int32_numpy(tri)
    h = hashlib.blake2b(t.tobytes(), digest_size=16).hexdigest()
    return f"3x{t.shape[0]}:{h}"


def as_int32_numpy(tri: ArrayLike) -> np.ndarray:
    """``tri`` as a C-contiguous int32 (F,3) numpy array; RenderError on a bad shape/dtype."""
    if isinstance(tri, torch.Tensor):
        if tri.dtype.is_floating_point or tri.dtype == torch.bool:
            raise RenderError(f"triangles must be an integer tensor, got {tri.dtype}")
        t = tri.detach().cpu().numpy()
    else:
        t = np.asarray(tri)
        if t.size == 0:
            t = t.reshape(0, 3).astype(np.int64)
        if not np.issubdtype(t.dtype, np.integer):
            raise RenderError(f"triangles must be an integer array, got dtype {t.dtype}")
    if t.ndim != 2 or t.shape[1] != 3:
        raise RenderError(f"triangles must have shape (F,3), got {tuple(t.shape)}")
    if t.size and (t.min() < 0 or t.max() > np.iinfo(np.int32).max):
        raise RenderError("triangle indices must be non-negative and fit in int32")
    return np.ascontiguousarray(t, dtype=np.int32)


@dataclass(eq=False)
class TopologyHash:
    """Edge adjacency of one triangle array.

    Attributes:
        opposite: (F,3) int32. ``opposite[t, k]`` is the vertex of the neighbouring triangle
            across edge k of triangle t (edge k is the one opposite corner k), or -1 for a
            boundary or non-manifold edge (always treated as a silhouette candidate).
        fingerprint: :func:`tri_fingerprint` of the triangles it was built from.
        num_faces: F.
        triangles: (F,3) int32 read-only copy of those triangles.
        max_index: largest vertex index in them (-1 when F = 0).

    On a GPU the hash also keeps the int32 device copy of the triangles
    (:meth:`device_triangles`) and remembers device tensors it has verified, so a render with
    the same triangles every epoch checks and uploads them once, not on every call.
    """

    opposite: np.ndarray
    fingerprint: str
    num_faces: int
    triangles: np.ndarray | None = None
    max_index: int = -1
    _nvdiffrast: dict = field(default_factory=dict, repr=False)
    _device: dict = field(default_factory=dict, repr=False)
    _verified: list = field(default_factory=list, repr=False)

    def matches(self, tri: ArrayLike) -> bool:
        """Whether ``tri`` (numpy or tensor) holds exactly the triangles of this hash.

        The hash's own arrays and device tensors it verified earlier (unchanged since: same object,
        same autograd version counter) are recognised without reading them; a host array is
        fingerprinted on the host; an unknown device tensor is read back once and remembered.
        """
        if tri is self.triangles or any(tri is t for t in self._device.values()):
            return True
        if isinstance(tri, torch.Tensor):
            for ref, version in self._verified:
                if ref() is tri and tri._version == version:
                    return True
            if tri.device.type == "meta":
                return False
            ok = tri_fingerprint(tri) == self.fingerprint
            if ok:
                self._verified = [(r, v) for r, v in self._verified if r() is not None]
                self._verified.append((weakref.ref(tri), tri._version))
            return ok
        return tri_fingerprint(tri) == self.fingerprint

    def check(self, tri: ArrayLike) -> None:
        """Raise :class:`RenderError` unless this hash was built from exactly ``tri``."""
        if not self.matches(tri):
            fp = "a meta tensor" if isinstance(tri, torch.Tensor) and tri.device.type == "meta" \
                else tri_fingerprint(tri)
            raise RenderError(
                "stale topology hash: it was built for a different triangle array "
                f"({self.num_faces} faces, {self.fingerprint}) than the one passed "
                f"({fp}); rebuild it with radmesh.render.topology_hash(tri) after every remesh")

    def device_triangles(self, device: torch.device) -> torch.Tensor:
        """The triangles as a contiguous int32 (F,3) tensor on ``device``, uploaded once per device."""
        key = str(device)
        if key not in self._device:
            tri = self.triangles if self.triangles is not None else np.zeros((0, 3), np.int32)
            self._device[key] = torch.as_tensor(np.array(tri, dtype=np.int32), device=device)
        return self._device[key]

    def nvdiffrast_hash(self, tri_cuda: torch.Tensor) -> Any:
        """nvdiffrast's own topology hash for the same triangles on ``tri_cuda``'s device."""
        key = str(tri_cuda.device)
        if key not in self._nvdiffrast:
            import nvdiffrast.torch as dr  # only reached when the backend is available
            self._nvdiffrast[key] = dr.antialias_construct_topology_hash(tri_cuda)
        return self._nvdiffrast[key]


def topology_hash(tri: ArrayLike) -> TopologyHash:
    """Build the silhouette-edge structure of ``tri`` (F,3), any integer numpy array or tensor.

    Rebuild it whenever the triangles change (after every remesh); :func:`antialias` checks the
    fingerprint and raises :class:`RenderError` on a stale hash.

    Example::

        h = topology_hash(faces)            # 2 ms at 15k faces
        img = antialias(color, rast, pos, tri, topology_hash=h)
    """
    t = as_int32_numpy(tri)
    F = t.shape[0]
    opp = np.full((F, 3), -1, dtype=np.int32)
    if F:
        # half-edge k of triangle f is the edge opposite corner k: (t[f,k+1], t[f,k+2])
        a = np.concatenate([t[:, 1], t[:, 2], t[:, 0]]).astype(np.int64)
        b = np.concatenate([t[:, 2], t[:, 0], t[:, 1]]).astype(np.int64)
        third = np.concatenate([t[:, 0], t[:, 1], t[:, 2]])
        lo = np.minimum(a, b)
        hi = np.maximum(a, b)
        key = lo * (int(t.max()) + 1) + hi
        order = np.argsort(key, kind="stable")
        ks = key[order]
        start = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
        count = np.diff(np.r_[start, ks.size])
        pairs = start[count == 2]
        e0 = order[pairs]
        e1 = order[pairs + 1]
        flat = opp.reshape(-1)  # index = f*3 + k ; half-edge id = k*F + f
        f0, k0 = e0 % F, e0 // F
        f1, k1 = e1 % F, e1 // F
        flat[f0 * 3 + k0] = third[e1]
        flat[f1 * 3 + k1] = third[e0]
    tri_ro = t.copy()
    tri_ro.flags.writeable = False
    return TopologyHash(opposite=opp, fingerprint=tri_fingerprint(t), num_faces=F, triangles=tri_ro,
                        max_index=int(t.max()) if F else -1)

"""A viewer session: the edit tree, its geometry on disk, autosave, and starting runs.

Folder layout (everything written atomically)::

    DIR/session.json            the tree (EditNode records), the current node, the input path
    DIR/original.npz            the input mesh in the user's units (vertices, faces[, corner_uvs])
    DIR/edits/<id>/base.npz     the edit's base geometry, in the run's normalized frame
                                (vertices, faces, base_origin = original face per base face or -1;
                                a branch adds user_vertices, the base in the user's units as exported)
    DIR/edits/<id>/selection.npz  (selection (V,) bool on the base)
    DIR/edits/<id>/run/         the Run's folder (config.json, log.csv, snapshots/, checkpoint.npz, final.*)
    DIR/edits/<id>/result.npz   the latest deformed state past the last snapshot (written at Stop and Done),
                                under the snapshot keys (``radmesh.run.types.mesh_state_arrays``)

``session.json`` is rewritten at every snapshot (from the worker thread, under a lock), so a crash
or kill loses at most one remesh interval; a node found "running" on load is "interrupted" and can
be resumed with :meth:`Session.resume`.

Every ``.npz`` carries a sha256 sidecar (``radmesh.run.schema``). On :meth:`Session.open`, damaged
snapshots and results are left out of their node's timeline and listed in ``session.damaged``.
A session holds its folder's lock (``DIR/.lock``, ``radmesh.run.lock``) until :meth:`close`: a
second process (another viewer) gets ``RunLocked``; this process may reopen the folder.

Example:
    >>> s = Session((V, F), "my_session")                              # doctest: +SKIP
    >>> e1 = s.new_edit("original", 0, selection=sel, guidance="target", target="t.obj", epochs=30)
    >>> w = s.start(e1.id); ...; w.stop()                               # doctest: +SKIP
    >>> Session.open("my_session").nodes.keys()                         # doctest: +SKIP
"""

from __future__ import annotations

import json
import shutil
import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from radmesh.atomic import atomic_write_text
from radmesh.errors import MeshError, RunError
from radmesh.run.lock import RunLock
from radmesh.run.run import restore_kept
from radmesh.run.schema import (SNAPSHOT_DIR, damage, parse_snapshot_name, read_npz, set_aside, snapshot_files,
                                write_npz)
from radmesh.run.types import Snapshot, load_snapshot, mesh_state_arrays
from radmesh.selection import selection_mask
from radmesh.session.tree import EditNode
from radmesh.session.worker import RunWorker

#: The kinds of worker :meth:`Session.start` can run an edit in.
WORKERS = ("thread", "process")

SESSION_VERSION = 1
TEXTURE_FILE = "texture.png"


@dataclass
class TimelineEntry:
    """One scrubbable state of a node: a remesh snapshot, the latest result, or the original."""

    name: str
    kind: str            # "original" | "snapshot" | "result"
    epoch: int
    faces: int
    path: Path | None


@dataclass
class NodeGeometry:
    """Geometry of one timeline entry.

    ``vertices (V,3) float64`` in the user's units; ``normalized (V,3)`` in the run's frame (equal
    to ``vertices`` for the original); ``faces (F,3) int64``; ``selection (V,) bool``;
    ``uv_origin (F,) int64``: the original face whose corner UVs this face keeps, or -1 (faces
    touching an edited region); ``normalization``: the run's ``Normalization`` or None.
    """

    vertices: np.ndarray
    normalized: np.ndarray
    faces: np.ndarray
    selection: np.ndarray
    uv_origin: np.ndarray
    normalization: Any
    epoch: int = 0
    layers: dict = field(default_factory=dict)
    original_xyz: np.ndarray | None = None


class Session:
    """The edit tree of one input mesh, stored in a folder.

    Args:
        mesh: a ``radmesh.mesh.Mesh`` (its ``corner_uvs`` are kept for export) or ``(V, F)``
            arrays, in the user's units.
        directory: the session folder (created; must be empty or absent). None makes a fresh
            temporary folder (autosave still happens there; :meth:`save` copies it elsewhere).
    """

    def __init__(self, mesh: Any, directory: str | Path | None = None) -> None:
        if hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
            V, F = mesh.vertices, mesh.faces
            uvs = getattr(mesh, "corner_uvs", None)
            src = getattr(mesh, "source_path", None)
            tex_path = getattr(mesh, "texture_path", None)
        else:
            V, F = mesh
            uvs, src, tex_path = None, None, None
        V = np.ascontiguousarray(np.asarray(V, dtype=np.float64))
        F = np.ascontiguousarray(np.asarray(F, dtype=np.int64))
        if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or len(V) == 0 or len(F) == 0:
            raise MeshError(f"a session needs vertices (V,3) and faces (F,3), got {V.shape} and {F.shape}")
        self.directory = Path(directory) if directory is not None else Path(tempfile.mkdtemp(prefix="radmesh-session-"))
        if (self.directory / "session.json").exists():
            raise RunError(f"{self.directory} already holds a session; open it with Session.open "
                           "(radmesh-viewer --session DIR) or choose another folder")
        self._folder_lock = RunLock(self.directory, command="radmesh session", share_in_process=True).acquire()
        self.damaged: list[tuple[Path, str]] = []
        self.original_vertices, self.original_faces = V, F
        self.corner_uvs = None if uvs is None else np.asarray(uvs, dtype=np.float64)
        self.source_path = None if src is None else str(src)
        self.nodes: dict[str, EditNode] = {"original": EditNode("original", status="original",
                                                                 guidance="", preset="")}
        self.current = "original"
        self._lock = threading.RLock()
        self._next_id = 1
        arrays = {"vertices": V, "faces": F, "corner_uvs": self.corner_uvs}
        write_npz(self.directory / "original.npz", arrays)
        self.has_texture = False
        if tex_path is not None and self.corner_uvs is not None:
            from radmesh.texture import load_texture

            self._texture = load_texture(tex_path)     # MeshError if unreadable
            self._write_texture(self._texture)
        self.save()

    # ---------------------------------------------------------------------------- persistence
    @classmethod
    def open(cls, directory: str | Path) -> "Session":
        """Load a session folder written by :meth:`save` (or by autosave).

        Raises:
            RunError: the folder is missing, has no ``session.json``, or it is unreadable.
        """
        d = Path(directory)
        if not (d / "session.json").is_file():
            raise RunError(f"cannot open session {d}: it has no session.json. A session folder holds "
                           "session.json and original.npz (written by the viewer's Save)")
        lock = RunLock(d, command="radmesh session", share_in_process=True).acquire()
        try:
            meta = json.loads((d / "session.json").read_text())
            z = read_npz(d / "original.npz")
            V, F = np.asarray(z["vertices"]), np.asarray(z["faces"])
            uvs = np.asarray(z["corner_uvs"]) if "corner_uvs" in z else None
        except RunError as e:
            lock.release()
            raise RunError(f"cannot open session {d}: {e}") from None
        except (OSError, ValueError, KeyError) as e:
            lock.release()
            raise RunError(f"cannot open session {d}: {e}. A session folder holds session.json and "
                           "original.npz (written by the viewer's Save)") from None
        self = cls.__new__(cls)
        self.directory = d
        self._folder_lock = lock
        self.damaged = []
        self.original_vertices, self.original_faces, self.corner_uvs = V, F, uvs
        self.source_path = meta.get("source_path")
        self.has_texture = bool(meta.get("texture")) and (d / TEXTURE_FILE).exists() and uvs is not None
        self.nodes = {}
        for nd in meta["nodes"]:
            node = EditNode.from_dict(nd)
            if node.status in ("running", "paused"):
                node.status = "interrupted"
            self.nodes[node.id] = node
        if "original" not in self.nodes:
            raise RunError(f"session {d} has no 'original' node; session.json is damaged")
        self.current = meta.get("current", "original")
        if self.current not in self.nodes:
            self.current = "original"
        self._next_id = int(meta.get("next_id", len(self.nodes)))
        self._lock = threading.RLock()
        for node in self.nodes.values():
            if not node.is_root:
                self._rescan_snapshots(node)
        return self

    def close(self) -> None:
        """Release the session folder's lock (stop any running edit first). Idempotent."""
        self._folder_lock.release()

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def to_json(self) -> str:
        with self._lock:
            return json.dumps({"version": SESSION_VERSION, "source_path": self.source_path,
                               "texture": TEXTURE_FILE if self.has_texture else None,
                               "current": self.current, "next_id": self._next_id,
                               "nodes": [n.to_dict() for n in self.nodes.values()]}, indent=1)

    def save(self, directory: str | Path | None = None) -> Path:
        """Write ``session.json`` (atomically). With another ``directory``, copy the whole session
        there first and continue in the new folder. Returns the session folder."""
        with self._lock:
            if directory is not None and Path(directory).resolve() != self.directory.resolve():
                dst = Path(directory)
                if (dst / "session.json").exists():
                    raise RunError(f"{dst} already holds a session; pick an empty folder")
                lock = RunLock(dst, command="radmesh session", share_in_process=True).acquire()
                try:
                    shutil.copytree(self.directory, dst, dirs_exist_ok=True,
                                    ignore=shutil.ignore_patterns(".lock"))
                except OSError as e:
                    lock.release()
                    raise RunError(f"cannot copy the session to {dst}: {e}") from None
                self._folder_lock.release()
                self._folder_lock, self.directory = lock, dst
            atomic_write_text(self.directory / "session.json", self.to_json())
            return self.directory

    # ---------------------------------------------------------------------------- the tree
    @property
    def root(self) -> EditNode:
        return self.nodes["original"]

    def children(self, node_id: str) -> list[EditNode]:
        return [self.nodes[c] for c in self.nodes[node_id].children]

    def node_dir(self, node_id: str) -> Path:
        return self.directory / "edits" / node_id

    def run_dir(self, node_id: str) -> Path:
        return self.node_dir(node_id) / "run"

    def _node(self, node_id: str) -> EditNode:
        try:
            return self.nodes[node_id]
        except KeyError:
            raise RunError(f"no edit {node_id!r} in this session (have {sorted(self.nodes)})") from None

    def timeline(self, node_id: str) -> list[TimelineEntry]:
        """The scrubbable states of a node, oldest first: its snapshots, then its latest result."""
        node = self._node(node_id)
        if node.is_root:
            return [TimelineEntry("original", "original", 0, len(self.original_faces), None)]
        out: list[TimelineEntry] = []
        for name in list(node.snapshots):
            p = self.run_dir(node_id) / SNAPSHOT_DIR / name
            epoch = (parse_snapshot_name(name) or (-1, 0))[1]
            out.append(TimelineEntry(name.removesuffix(".npz"), "snapshot", epoch, -1, p))
        res = self.node_dir(node_id) / "result.npz"
        if res.exists():
            out.append(TimelineEntry("result", "result", node.epoch, -1, res))
        return out

    def geometry(self, node_id: str, index: int = -1) -> NodeGeometry:
        """The geometry of timeline entry ``index`` of a node (negative indices count from the end)."""
        node = self._node(node_id)
        if node.is_root:
            V, F = self.original_vertices, self.original_faces
            return NodeGeometry(V, V, F, np.zeros(len(V), bool), np.arange(len(F), dtype=np.int64), None)
        tl = self.timeline(node_id)
        if not tl:
            raise RunError(f"edit {node_id} has no snapshot yet (status {node.status}); start it first")
        try:
            e = tl[index]
        except IndexError:
            raise RunError(f"edit {node_id} has {len(tl)} timeline entries; index {index} is out of range") from None
        from radmesh.mesh import Normalization

        norm = Normalization.from_dict(node.normalization) if node.normalization else None
        s = load_snapshot(e.path)  # a snapshot, or the latest result under the same keys
        Vn, F, sel, fo, epoch = s.vertices, s.faces, s.selection, s.face_origin, s.epoch
        layers, oxyz = dict(s.layers), s.original_xyz
        uv = self._uv_origin(node_id, np.asarray(F), fo, sel)
        V = norm.inverse(Vn) if norm is not None else np.asarray(Vn, dtype=np.float64)
        if norm is not None:
            V0n, sel0, V0 = self._user_frame(node_id, norm)
            V = restore_kept(V, np.asarray(Vn, dtype=np.float64), np.asarray(sel, bool), V0n, sel0, V0)
        if oxyz is not None:
            oxyz = np.asarray(norm.inverse(oxyz) if norm is not None else oxyz, dtype=np.float64)
        return NodeGeometry(np.asarray(V), np.asarray(Vn, dtype=np.float64), np.asarray(F, dtype=np.int64),
                            np.asarray(sel, bool), uv, norm, epoch, layers, oxyz)

    def _user_frame(self, node_id: str, norm: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The input of an edit's run as :func:`radmesh.run.run.restore_kept` pairs it up.

        Parameters
        ----------
        node_id : str
            An edit (not the original).
        norm : Normalization
            The edit's run frame.

        Returns
        -------
        V0n : (V0,3) float64
            The base in the run's normalized frame, exactly as the run holds it.
        sel0 : (V0,) bool
            The base's selection.
        V0 : (V0,3) float64
            The base in the user's units: the input file's numbers for an edit of the original,
            the parent's exported entry for a branch.
        """
        node = self._node(node_id)
        d = self.node_dir(node_id)
        z = read_npz(d / "base.npz")
        V = np.asarray(z["vertices"], dtype=np.float64)
        sel0 = np.asarray(read_npz(d / "selection.npz")["selection"], bool)
        if node.parent == "original":
            return np.asarray(norm.apply(V)), sel0, V  # the run normalized the user's numbers itself
        if "user_vertices" in z:
            return V, sel0, np.asarray(z["user_vertices"], dtype=np.float64)
        # a folder written before branches recorded it: the parent's entry as it exports now
        return V, sel0, self.geometry(node.parent, node.parent_snapshot).vertices

    def _uv_origin(self, node_id: str, F: np.ndarray, face_origin: np.ndarray, selection: np.ndarray) -> np.ndarray:
        """Input face whose UVs each face keeps (-1: made by remeshing or touching the selection)."""
        base_origin = np.asarray(read_npz(self.node_dir(node_id) / "base.npz")["base_origin"], dtype=np.int64)
        fo = np.asarray(face_origin).astype(np.int64)
        ok = (fo >= 0) & (fo < len(base_origin))
        uv = np.where(ok, base_origin[np.clip(fo, 0, len(base_origin) - 1)], -1)
        uv[np.asarray(selection, bool)[np.asarray(F, np.int64)].any(axis=1)] = -1
        return uv

    def live_uvs(self, node_id: str, faces: np.ndarray, face_origin: np.ndarray,
                 selection: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Like :meth:`kept_uvs` for a running edit's current mesh: ``faces (F,3)``, its run's
        ``face_origin (F,)`` and ``selection (V,)``. Returns ``(corner_uvs (F,3,2), kept (F,))``."""
        if self.corner_uvs is None:
            raise MeshError("this session's mesh has no UVs (load an OBJ with vt coordinates)")
        uo = self._uv_origin(node_id, faces, face_origin, selection)
        kept = uo >= 0
        uv = np.zeros((len(uo), 3, 2))
        uv[kept] = self.corner_uvs[uo[kept]]
        return uv, kept

    def new_edit(self, parent: str, snapshot: int = -1, *, selection: np.ndarray | None,
                 prompt: str = "", negative_prompt: str = "", preset: str = "local",
                 guidance: str = "target", target: str | None = None, epochs: int | None = None,
                 overrides: Sequence[str] = ()) -> EditNode:
        """Make a child of ``parent`` whose base is the parent's timeline entry ``snapshot``.

        Args:
            selection: (V,) bool on that base (None or all True: a global deformation).
            prompt, negative_prompt: the text (ignored by target guidance).
            preset: ``"local"`` or ``"global"``; guidance: a kind of ``available_guidance()``.
            target: the reference mesh path for target guidance.
            epochs: None keeps the preset's count.
            overrides: extra dotted ``RunConfig`` overrides (``"optim.lr=0.002"``).

        Returns:
            The new node (status ``"new"``); start it with :meth:`start`.
        """
        with self._lock:
            p = self._node(parent)
            g = self.geometry(parent, snapshot)
            if selection is not None:
                selection = selection_mask(selection, len(g.vertices), require_nonempty=True,
                                           name=f"selection (on {p.label()}, entry {snapshot})")
            if guidance == "target" and not target:
                raise RunError("target guidance needs a target mesh: choose one with the file picker")
            idx = len(self.timeline(parent)) + snapshot if snapshot < 0 else snapshot
            nid = f"edit-{self._next_id}"
            self._next_id += 1
            node = EditNode(nid, parent=parent, parent_snapshot=int(idx), prompt=prompt,
                            negative_prompt=negative_prompt, preset=preset, guidance=guidance,
                            target=None if target is None else str(target),
                            epochs=None if epochs is None else int(epochs), overrides=list(overrides),
                            status="new",
                            normalization=None if g.normalization is None else g.normalization.to_dict())
            d = self.node_dir(nid)
            d.mkdir(parents=True, exist_ok=True)
            base = {"vertices": g.normalized, "faces": g.faces, "base_origin": g.uv_origin}
            if g.normalization is not None:
                base["user_vertices"] = g.vertices  # what the branch's exports keep, bit for bit
            write_npz(d / "base.npz", base)
            sel = np.ones(len(g.vertices), bool) if selection is None else selection
            write_npz(d / "selection.npz", {"selection": sel})
            self.nodes[nid] = node
            p.children.append(nid)
            self.current = nid
            self.save()
            return node

    def base(self, node_id: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, Any]:
        """``(V, F, selection, normalization)`` an edit starts from (V in the normalized frame when
        normalization is not None, else in the user's units)."""
        node = self._node(node_id)
        if node.is_root:
            raise RunError("the original is not an edit; make one with new_edit")
        d = self.node_dir(node_id)
        z = read_npz(d / "base.npz")
        V, F = np.asarray(z["vertices"]), np.asarray(z["faces"])
        sel = np.asarray(read_npz(d / "selection.npz")["selection"], bool)
        from radmesh.mesh import Normalization

        norm = Normalization.from_dict(node.normalization) if node.parent != "original" and node.normalization else None
        return V, F, sel, norm

    # ---------------------------------------------------------------------------- runs
    def build_config(self, node_id: str) -> Any:
        """The ``RunConfig`` of an edit: its preset, guidance fields, epochs and overrides."""
        from radmesh.config import RunConfig

        n = self._node(node_id)
        ov: dict[str, Any] = {"guidance.kind": n.guidance, "guidance.prompt": n.prompt,
                              "guidance.negative_prompt": n.negative_prompt, "guidance.target": n.target}
        if n.epochs is not None:
            ov["epochs"] = int(n.epochs)
        cfg = RunConfig.preset(n.preset).with_overrides(ov)
        return cfg.with_overrides(list(n.overrides)) if n.overrides else cfg

    def start(self, node_id: str, *, guidance_factory: Callable[[Any], Any] | None = None,
              torch_threads: int | None = None, queue_size: int = 4,
              costly_layers_every: int = 5, publish_layers: bool = True,
              worker: str = "thread") -> Any:
        """Start the run of a ``"new"`` edit. Returns the started worker.

        ``guidance_factory(config) -> Guidance`` overrides how the guidance is built (default:
        ``radmesh.guidance.make_guidance`` from the node's fields). ``publish_layers`` and
        ``costly_layers_every`` go to the worker (attribute layers with the updates).
        ``worker``: ``"thread"`` (a :class:`RunWorker`, the run lives in this process) or
        ``"process"`` (a :class:`radmesh.session.ProcessRunWorker`: the run is built and stepped in
        a spawned child, immune to a GUI holding the GIL; ``guidance_factory`` must then be
        picklable, e.g. a module-level function). Either way the session's hooks (autosave of
        ``session.json`` and ``result.npz``) run in this process."""
        node = self._node(node_id)
        if node.is_root:
            raise RunError("the original cannot be run; make an edit with new_edit first")
        if node.status not in ("new", "failed"):
            raise RunError(f"edit {node_id} is {node.status}; resume it or make a new edit")
        config = self.build_config(node_id)
        V, F, sel, norm = self.base(node_id)
        run_dir = self.run_dir(node_id)
        if run_dir.exists():
            shutil.rmtree(run_dir)
        mesh: Any = (V, F)
        if norm is None and node.parent == "original" and self.source_path is not None:
            mesh = _SourceMesh(V, F, self.source_path)

        user = self._user_frame(node_id, norm)[2] if norm is not None else None
        make_run = _NewRun(mesh, None if sel.all() else sel, config, guidance_factory or _default_guidance,
                           run_dir, norm, user)
        return self._launch(node, make_run, torch_threads, queue_size, config.epochs, worker,
                            costly_layers_every=costly_layers_every, publish_layers=publish_layers)

    def resume(self, node_id: str, *, guidance: Any = None, torch_threads: int | None = None,
               queue_size: int = 4, costly_layers_every: int = 5, publish_layers: bool = True,
               worker: str = "thread") -> Any:
        """Continue a stopped or interrupted edit from its checkpoint (or last snapshot).
        ``worker`` as in :meth:`start` (``guidance`` must be picklable for ``"process"``)."""
        node = self._node(node_id)
        if node.status not in ("stopped", "interrupted", "paused"):
            raise RunError(f"edit {node_id} is {node.status}; only stopped or interrupted edits resume")

        return self._launch(node, _ResumeRun(self.run_dir(node_id), guidance), torch_threads, queue_size,
                            node.total_epochs, worker,
                            costly_layers_every=costly_layers_every, publish_layers=publish_layers)

    def _launch(self, node: EditNode, make_run: Callable[[], Any], torch_threads: int | None,
                queue_size: int, total: int, worker: str = "thread", **worker_options: Any) -> Any:
        if worker not in WORKERS:
            raise RunError(f"worker must be one of {WORKERS}, got {worker!r}")
        with self._lock:
            node.status = "running"
            node.error = None
            node.total_epochs = int(total)
            self.current = node.id
            self.save()
        cls: Any = RunWorker
        if worker == "process":
            from radmesh.session.process_worker import ProcessRunWorker as cls
        w = cls(make_run, queue_size=queue_size, torch_threads=torch_threads,
                on_started=lambda run: self._autosave(node.id, run, None),
                on_snapshot=lambda run, s: self._autosave(node.id, run, s),
                on_finished=lambda run, kind: self._finished(node.id, run, kind), **worker_options)
        try:
            return w.start()
        except RunError as e:        # e.g. an unpicklable guidance factory for the process worker
            with self._lock:
                node.status, node.error = "failed", str(e)
                self.save()
            raise

    # worker-thread hooks -----------------------------------------------------------------------
    def _autosave(self, node_id: str, run: Any, snapshot: Snapshot | None) -> None:
        with self._lock:
            node = self.nodes[node_id]
            node.normalization = run.normalization.to_dict()
            node.snapshots = [Path(s.path).name if s.path is not None else f"{s.name}.npz"
                              for s in run.snapshots]
            node.epoch = int(run.epoch)
            node.total_epochs = int(run.total_epochs)
            if snapshot is not None and int(snapshot.epoch) == int(run.epoch):
                # the snapshot just written is the latest state: a result.npz would duplicate it
                # (and cost every layer again); drop an older one so the timeline ends here
                (self.node_dir(node_id) / "result.npz").unlink(missing_ok=True)
            else:
                self._write_result(node_id, run)
            self.save()

    def _finished(self, node_id: str, run: Any, kind: str) -> None:
        with self._lock:
            node = self.nodes[node_id]
            node.status = {"done": "done", "stopped": "stopped"}.get(kind, "failed")
            node.epoch = int(run.epoch)
            node.seconds = float(getattr(run, "seconds", 0.0))
            node.snapshots = [Path(s.path).name if s.path is not None else f"{s.name}.npz"
                              for s in run.snapshots]
            try:
                if kind != "error":
                    self._write_result(node_id, run)
                self.save()
            finally:
                close = getattr(run, "close", None)  # release the run folder's lock
                if close is not None:
                    close()

    def _write_result(self, node_id: str, run: Any) -> None:
        layers = run.layers() if hasattr(run, "layers") else {}
        arrays = mesh_state_arrays(run.vertices, run.faces, run.selection,
                                   getattr(run, "face_origin", np.full(len(run.faces), -1)),
                                   getattr(run, "original_xyz", None), int(run.epoch), layers)
        # uncompressed: written from the worker thread at every snapshot, zlib would stall the run
        write_npz(self.node_dir(node_id) / "result.npz", arrays, compressed=False)

    def mark_error(self, node_id: str, message: str) -> None:
        """Record a failed run (called by the GUI on an ``"error"`` update)."""
        with self._lock:
            node = self._node(node_id)
            node.status = "failed"
            node.error = message
            self.save()

    def _rescan_snapshots(self, node: EditNode) -> None:
        """After a crash the snapshot folder may be ahead of session.json: trust the folder. Damaged
        snapshots (and a damaged result.npz) leave the timeline and go to ``self.damaged``."""
        files = snapshot_files(self.run_dir(node.id))
        intact = []
        for p in files:
            why = damage(p)
            if why is None:
                intact.append(p.name)
            else:
                self.damaged.append((p, why))
        if files:
            node.snapshots = intact
        res = self.node_dir(node.id) / "result.npz"
        if res.exists():
            why = damage(res)
            if why is not None:
                self.damaged.append((res, why))
                set_aside(res)

    # ---------------------------------------------------------------------------- export
    def export(self, node_id: str, path: str | Path, index: int = -1) -> Path:
        """Write timeline entry ``index`` of a node as OBJ/PLY (by suffix) in the user's units.

        The selection is written as a vertex attribute; corner UVs of the input are kept on the
        faces outside every edited region (``NodeGeometry.uv_origin``)."""
        from radmesh.mesh import save_mesh

        g = self.geometry(node_id, index)
        path = Path(path)
        kwargs: dict[str, Any] = {"vertex_attributes": {"selection": g.selection.astype(np.float64)}}
        if self.corner_uvs is not None:
            uv = np.zeros((len(g.faces), 3, 2))
            keep = g.uv_origin >= 0
            uv[keep] = self.corner_uvs[g.uv_origin[keep]]
            kwargs["corner_uvs"] = uv
            if self.has_texture and path.suffix.lower() == ".obj":
                kwargs["texture_path"] = self.directory / TEXTURE_FILE
        save_mesh(path, g.vertices, g.faces, **kwargs)
        return path

    # ---------------------------------------------------------------------------- textures
    def texture(self) -> np.ndarray | None:
        """The input's texture image ``(H,W,3|4) uint8`` (row 0 = top), or None."""
        if not self.has_texture:
            return None
        tex = getattr(self, "_texture", None)
        if tex is None:
            from radmesh.texture import load_texture

            tex = self._texture = load_texture(self.directory / TEXTURE_FILE)
        return tex

    def _write_texture(self, tex: np.ndarray) -> None:
        import io

        from PIL import Image

        from radmesh.atomic import atomic_write_bytes

        buf = io.BytesIO()
        Image.fromarray(tex).save(buf, format="PNG")
        atomic_write_bytes(self.directory / TEXTURE_FILE, buf.getvalue())
        self.has_texture = True

    def kept_uvs(self, node_id: str, index: int = -1) -> tuple[np.ndarray, np.ndarray]:
        """``(corner_uvs (F,3,2), kept (F,) bool)`` of a timeline entry: the input's corner UVs,
        bit-identical, on the faces outside every edit (``kept``); zeros elsewhere."""
        if self.corner_uvs is None:
            raise MeshError("this session's mesh has no UVs (load an OBJ with vt coordinates)")
        g = self.geometry(node_id, index)
        kept = g.uv_origin >= 0
        uv = np.zeros((len(g.faces), 3, 2))
        uv[kept] = self.corner_uvs[g.uv_origin[kept]]
        return uv, kept

    def textured(self, node_id: str, index: int = -1, *, fill: str = "nearest") -> "TexturedGeometry":
        """Timeline entry ``index`` with a complete atlas: kept faces keep the input's UVs, the
        edited and remesh-made faces are unwrapped with xatlas into a free region of the texture
        (``radmesh.texture.unwrap_new_faces``). Works on untextured meshes too (all faces new,
        neutral atlas)."""
        from radmesh.texture import unwrap_new_faces

        g = self.geometry(node_id, index)
        if self.corner_uvs is None:
            uv, kept = None, np.zeros(len(g.faces), bool)
        else:
            uv, kept = self.kept_uvs(node_id, index)
        uv2, tex, rep = unwrap_new_faces(g.normalized, g.faces, uv, ~kept, self.texture(), fill=fill,
                                         return_report=True)
        return TexturedGeometry(g.vertices, g.faces, uv2, tex, kept, rep)

    def export_textured(self, node_id: str, path: str | Path, index: int = -1, *,
                        fill: str = "nearest") -> tuple[Path, Path, Path]:
        """Write timeline entry ``index`` as OBJ + MTL + PNG (user's units) with the new
        geometry unwrapped (see :meth:`textured`). Returns the three paths."""
        from radmesh.texture import export_textured_obj

        t = self.textured(node_id, index, fill=fill)
        return export_textured_obj(path, t.vertices, t.faces, t.corner_uvs, t.texture)


@dataclass
class TexturedGeometry:
    """A mesh with a complete atlas: ``vertices (V,3)`` (user's units), ``faces (F,3)``,
    ``corner_uvs (F,3,2)``, ``texture (H,W,C) uint8``, ``kept (F,) bool`` (faces whose UVs are the
    input's), ``report`` (``radmesh.texture.UnwrapReport``)."""

    vertices: np.ndarray
    faces: np.ndarray
    corner_uvs: np.ndarray
    texture: np.ndarray
    kept: np.ndarray
    report: Any


@dataclass
class _NewRun:
    """Builds a new edit's run (picklable, so a process worker can call it in its child)."""

    mesh: Any
    selection: np.ndarray | None
    config: Any
    guidance_factory: Callable[[Any], Any]
    run_dir: Path
    normalization: Any
    user_vertices: np.ndarray | None = None

    def __call__(self) -> Any:
        from radmesh.run import Run

        guidance = self.guidance_factory(self.config)
        return Run(self.mesh, self.selection, self.config, guidance, out_dir=self.run_dir,
                   normalization=self.normalization, user_vertices=self.user_vertices)


@dataclass
class _ResumeRun:
    """Resumes a run from its folder (picklable)."""

    run_dir: Path
    guidance: Any = None

    def __call__(self) -> Any:
        from radmesh.run import Run

        return Run.resume(self.run_dir, guidance=self.guidance)


@dataclass
class _SourceMesh:
    """(V, F) plus the input path, so the run's summary names the user's file."""

    vertices: np.ndarray
    faces: np.ndarray
    source_path: str


def _default_guidance(config: Any) -> Any:
    from radmesh.guidance import make_guidance

    return make_guidance(config.guidance.kind, **config.guidance_options())

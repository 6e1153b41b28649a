"""The edit tree: ``original → edit 1 "prompt…" → edit 2 …`` with branches.

Plain data, serialised to ``session.json``. Geometry lives in files next to it (see
:mod:`radmesh.session.session`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

NODE_STATUSES = ("original", "new", "running", "paused", "stopped", "done", "failed", "interrupted")


@dataclass
class EditNode:
    """One node of the edit tree.

    Attributes:
        id: ``"original"`` for the root, else ``"edit-<n>"``.
        parent: parent node id (None for the root).
        parent_snapshot: index into the parent's timeline this edit starts from (None for the root).
        prompt, negative_prompt, preset, guidance, target, epochs, overrides: what the edit asks for
            (``overrides`` are dotted ``RunConfig`` overrides such as ``"optim.lr=0.002"``).
        status: one of :data:`NODE_STATUSES`.
        epoch: completed epochs; total_epochs: requested epochs.
        snapshots: snapshot file names (relative to the node's run folder), in order.
        normalization: the run's ``Normalization.to_dict()`` (None for the root).
        children: child ids in creation order.
        error: the last error message, if the run failed.
    """

    id: str
    parent: str | None = None
    parent_snapshot: int | None = None
    prompt: str = ""
    negative_prompt: str = ""
    preset: str = "local"
    guidance: str = "target"
    target: str | None = None
    epochs: int | None = None
    overrides: list[str] = field(default_factory=list)
    status: str = "new"
    epoch: int = 0
    total_epochs: int = 0
    snapshots: list[str] = field(default_factory=list)
    normalization: dict | None = None
    children: list[str] = field(default_factory=list)
    error: str | None = None
    seconds: float = 0.0

    @property
    def is_root(self) -> bool:
        return self.parent is None

    def label(self, width: int = 28) -> str:
        """Short display label, e.g. ``edit 2 "a pineapple on the h…"``."""
        if self.is_root:
            return "original"
        text = self.prompt or (f"target {self.target}" if self.guidance == "target" and self.target else self.guidance)
        if len(text) > width:
            text = text[: width - 1] + "…"
        return f'{self.id.replace("-", " ")} "{text}"'

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "EditNode":
        known = {k: d[k] for k in cls.__dataclass_fields__ if k in d}
        node = cls(**known)
        if node.status not in NODE_STATUSES:
            node.status = "interrupted"
        return node

"""Ramp schedule strings, as used for learning rates, loss weights and remesh target lengths.

Grammar (phases separated by ``;``; each phase is ``START[>END][:N]``)::

    "1.0"                         constant forever
    "0.0>0.25:1000; 0.25>0.4:700" ramp 0→0.25 over epochs 1..1000, then 0.25→0.4 over 1001..1700,
                                  then 0.4 forever
    "1.7>1.3:10; 1.3>1:5"         the local preset's target-length multipliers per remesh index

A ramp phase over its epochs e ∈ (c, c+N] has value START + (END−START)/(N−1)·(e−1−c): it hits
START at its first epoch and END at its last (N = 1 gives END). A constant phase with ``:N`` lasts N
epochs; one without ``:N`` lasts forever. After the last phase its end value holds. Epochs are
1-based; evaluating at 0 extrapolates the first phase one step back (the initial remesh's f(0)).

Example
-------
>>> s = Schedule.parse("1.7>1.3:10; 1.3>1:5")
>>> round(s(0), 4), s(1), s(10), s(11), s(15), s(99)
(1.7444, 1.7, 1.3, 1.3, 1.0, 1.0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from radmesh.errors import ConfigError


@dataclass(frozen=True)
class _Phase:
    start: float
    end: float
    length: int | None  # None: lasts forever (constant phases only)


@dataclass(frozen=True)
class Schedule:
    """A parsed ramp schedule; call it with a 1-based epoch (or remesh index) to get its value."""

    text: str
    phases: tuple[_Phase, ...]

    @staticmethod
    def parse(text: str | float | int) -> "Schedule":
        """Parse a schedule string (or a bare number). Raises ``ConfigError`` on bad syntax."""
        if isinstance(text, (int, float)) and not isinstance(text, bool):
            text = repr(float(text))
        if not isinstance(text, str) or not text.strip():
            raise ConfigError(f"schedule must be a non-empty string like '0.0>0.25:1000', got {text!r}")
        phases: list[_Phase] = []
        parts = [p.strip() for p in text.split(";") if p.strip()]
        for i, part in enumerate(parts):
            try:
                body, _, n_txt = part.partition(":")
                start_txt, sep, end_txt = body.partition(">")
                start = float(start_txt)
                end = float(end_txt) if sep else start
                length = int(n_txt) if n_txt.strip() else None
            except ValueError:
                raise ConfigError(f"bad schedule phase {part!r} in {text!r}: expected START[>END][:N]") from None
            if not (math.isfinite(start) and math.isfinite(end)):
                raise ConfigError(f"schedule phase {part!r} in {text!r} has a non-finite value")
            if sep and length is None:
                raise ConfigError(f"ramp phase {part!r} in {text!r} needs a length ':N'")
            if length is not None and length < 1:
                raise ConfigError(f"phase {part!r} in {text!r}: N must be >= 1")
            if length is None and i != len(parts) - 1:
                raise ConfigError(f"phase {part!r} in {text!r} lasts forever but is not the last phase")
            phases.append(_Phase(start, end, length))
        return Schedule(text, tuple(phases))

    def __call__(self, epoch: int) -> float:
        c = 0
        for ph in self.phases:
            if ph.length is None:
                return ph.start
            if epoch <= c + ph.length:
                if ph.length == 1:
                    return ph.end
                return ph.start + (ph.end - ph.start) / (ph.length - 1) * (epoch - 1 - c)
            c += ph.length
        return self.phases[-1].end

    def is_zero(self) -> bool:
        """True when the schedule is identically zero (e.g. stage II can be skipped)."""
        return all(ph.start == 0.0 and ph.end == 0.0 for ph in self.phases)

"""Sweeps of many runs on Ray: ``radmesh batch jobs.toml --out DIR``.

- :mod:`radmesh.batch.jobs`: the jobs file (``[[job]]`` entries and a ``[grid]``), stable job ids,
  validation;
- :mod:`radmesh.batch.driver`: the sweep on a local Ray or a cluster, faults, progress, manifest;
- :mod:`radmesh.batch.worker`: one job in a Ray worker process (cached guidance, resume, copy-back);
- :mod:`radmesh.batch.progress`: the progress board the workers report to (an actor);
- :mod:`radmesh.batch.results`: ``results.md`` / ``results.csv`` / ``gallery.html``.

Ray is the ``[batch]`` extra (``pip install 'radmesh[batch]'``); nothing else in RADmesh needs it.

Example
-------
>>> from radmesh.batch import BatchOptions, load_jobs, run_batch
>>> report = run_batch(load_jobs("jobs.toml"), BatchOptions(out="sweeps/t1", cpus_per_run=1))  # doctest: +SKIP
"""

from importlib import import_module
from typing import Any

#: Public name → the submodule that defines it. Imported on first use, so that a Ray actor whose
#: class lives in a light submodule (``radmesh.batch.progress``) starts without loading torch.
_WHERE = {"BatchOptions": "driver", "BatchReport": "driver", "BatchUnavailable": "driver",
          "read_manifest": "driver", "require_ray": "driver", "run_batch": "driver", "sweep_scratch": "driver",
          "Job": "jobs", "JobsError": "jobs", "load_jobs": "jobs", "validate_jobs": "jobs",
          "write_results": "results"}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(import_module(f"radmesh.batch.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'radmesh.batch' has no attribute {name!r}")


__all__ = sorted(_WHERE)

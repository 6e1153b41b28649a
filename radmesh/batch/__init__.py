"""Sweeps of many runs on Ray: ``radmesh batch jobs.toml --out DIR``.

- :mod:`radmesh.batch.jobs`: the jobs file (``[[job]]`` entries and a ``[grid]``), stable job ids,
  validation;
- :mod:`radmesh.batch.driver`: the sweep on a local Ray or a cluster, faults, progress, manifest;
- :mod:`radmesh.batch.worker`: one job in a Ray worker process (cached guidance, resume, copy-back);
- :mod:`radmesh.batch.results`: ``results.md`` / ``results.csv`` / ``gallery.html``.

Ray is the ``[batch]`` extra (``pip install 'radmesh[batch]'``); nothing else in RADmesh needs it.

Example
-------
>>> from radmesh.batch import BatchOptions, load_jobs, run_batch
>>> report = run_batch(load_jobs("jobs.toml"), BatchOptions(out="sweeps/t1", cpus_per_run=1))  # doctest: +SKIP
"""

from radmesh.batch.driver import (BatchOptions, BatchReport, BatchUnavailable, read_manifest, require_ray,
                                  run_batch, sweep_scratch)
from radmesh.batch.jobs import Job, JobsError, load_jobs, parse_jobs, validate_jobs
from radmesh.batch.results import write_results

__all__ = ["BatchOptions", "BatchReport", "BatchUnavailable", "Job", "JobsError", "load_jobs", "parse_jobs",
           "read_manifest", "require_ray", "run_batch", "sweep_scratch", "validate_jobs", "write_results"]

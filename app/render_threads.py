"""Lower the scheduling priority of software-GL render threads (Mesa llvmpipe), Linux only."""

from __future__ import annotations

import os
from pathlib import Path

#: Thread-name prefixes of software rasterizer threads (Mesa's llvmpipe names them llvmpipe-N).
SOFTWARE_GL_THREADS = ("llvmpipe",)


def lower_render_thread_priority(nice: int = 10, task_dir: str | Path = "/proc/self/task") -> list[int]:
    """Raise the nice value of this process's software-GL rasterizer threads to ``nice``.

    Under software OpenGL (Mesa llvmpipe, e.g. Xvfb or a headless box) every frame the viewer
    draws is rasterized by llvmpipe's worker threads, one per core, which then compete with the
    optimizer for the CPU. At a lower priority they only use what the optimizer leaves; frames
    still draw, they just yield first. With a hardware GPU there are no such threads and nothing
    changes. Raising a nice value needs no privileges; threads already at least that nice are
    left alone.

    Parameters:
        nice: the nice value to give them (0..19; 0 does nothing).
        task_dir: the process's thread directory (``/proc/self/task``; a parameter for tests).

    Returns:
        The thread ids whose priority was lowered (empty where ``/proc`` or
        ``os.setpriority`` are missing, or no software-GL thread exists).

    Example:
        >>> import polyscope as ps; ps.init()                    # doctest: +SKIP
        >>> lower_render_thread_priority(10)                      # doctest: +SKIP
        [31201, 31202]
    """
    if not 0 <= nice <= 19:
        raise ValueError(f"nice must be in 0..19, got {nice}")
    tasks = Path(task_dir)
    if nice == 0 or not hasattr(os, "setpriority") or not tasks.is_dir():
        return []
    lowered = []
    for t in sorted(tasks.iterdir()):
        try:
            name = (t / "comm").read_text().strip()
            if not name.startswith(SOFTWARE_GL_THREADS):
                continue
            tid = int(t.name)
            if os.getpriority(os.PRIO_PROCESS, tid) >= nice:
                continue
            os.setpriority(os.PRIO_PROCESS, tid, nice)
            lowered.append(tid)
        except (OSError, ValueError):   # the thread ended meanwhile, or not permitted: leave it
            continue
    return lowered

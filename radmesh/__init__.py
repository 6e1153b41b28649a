"""RADmesh: remesh-aware, text-guided mesh deformation.

The headless library. Submodules are the things a user names: ``mesh``, ``deform``, ``remesh``,
``render``, ``guidance``, ``run``, ``session``, ``evaluate``. It never imports the GUI (``app``).
"""

import os as _os

# The renderer's numba kernels and torch both use OpenMP on a couple of cores. With libgomp's default
# active wait, each side's idle threads spin and starve the other (an epoch ran 5x slower). Passive
# waiting fixes it; it only takes effect if radmesh is imported before torch (the CLI and the viewer
# do), and a user's own OMP_WAIT_POLICY wins.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from radmesh.errors import (ConfigError, GuidanceUnavailable, MeshError, RadmeshError, RenderError,
                            RunError, SelectionError)

__version__ = "0.1.0"

__all__ = ["ConfigError", "GuidanceUnavailable", "MeshError", "RadmeshError", "RenderError",
           "RunError", "SelectionError", "__version__"]

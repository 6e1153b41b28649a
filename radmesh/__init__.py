"""RADmesh: remesh-aware, text-guided mesh deformation.

The headless library. Submodules are the things a user names: ``mesh``, ``deform``, ``remesh``,
``render``, ``guidance``, ``run``, ``session``, ``evaluate``. It never imports the GUI (``app``).
"""

from radmesh.errors import (ConfigError, GuidanceUnavailable, MeshError, RadmeshError, RenderError,
                            RunError, SelectionError)

__version__ = "0.1.0"

__all__ = ["ConfigError", "GuidanceUnavailable", "MeshError", "RadmeshError", "RenderError",
           "RunError", "SelectionError", "__version__"]

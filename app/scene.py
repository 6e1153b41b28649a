"""Names of the viewer's polyscope structures and its colours."""

from __future__ import annotations

import numpy as np

MESH = "mesh"
CORR = "on original surface"
LAYER_SELECTION = "selection colours"
LAYER_TEXTURE = "texture"
CMAPS = {"selection": "blues", "displacement": "viridis", "displacement_original": "viridis",
         "scale": "coolwarm", "rotation_angle": "magma", "optimizer_activity": "inferno",
         "face_quality": "turbo", "face_origin": "rainbow", "preserved": "coolwarm"}
RANGES = {"selection": (0.0, 1.0), "preserved": (0.0, 1.0), "face_quality": (0.0, 1.0)}
SELECTED_RGB = np.array([0.95, 0.30, 0.08])
#: The shown edit's own selection (what it deforms), where the next selection does not cover it.
EDITED_RGB = np.array([0.42, 0.60, 0.86])
UNSELECTED_RGB = np.array([0.78, 0.78, 0.78])
PANEL_W = 380

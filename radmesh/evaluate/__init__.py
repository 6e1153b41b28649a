"""Evaluation and reports: the paper's metrics (FQ, face count, topology, locality, Chamfer /
Hausdorff, CLIP and VQA scores), report pictures, and the ``radmesh eval`` command.

Example::

    from radmesh.evaluate import evaluate
    res = evaluate("runs/cow-wings")          # also writes runs/cow-wings/eval/report.md
    res["fq_mean"], res["faces"], res["clip_score"], res["skipped"]
"""

from radmesh.evaluate.batch import batch_table, table_rows
from radmesh.evaluate.cameras import CLIP_AZIMUTHS, CLIP_ELEVATIONS, ViewCameras, orbit_cameras
from radmesh.evaluate.clip import ClipScorer, clip_views, load_clip
from radmesh.evaluate.distance import sample_surface, surface_distance
from radmesh.evaluate.edges import edge_length_metrics
from radmesh.evaluate.locality import growth_metrics, selected_area, unselected_drift
from radmesh.evaluate.pictures import before_after, evolution_strip, plot_log, turntable_grid
from radmesh.evaluate.quality import face_quality_stats, face_quality_values
from radmesh.evaluate.raster import shade_views
from radmesh.evaluate.report import evaluate, evaluate_mesh, evaluate_run, write_report
from radmesh.evaluate.rundir import RunRecord, load_run_dir, read_log, read_mesh
from radmesh.evaluate.topology import topology_metrics
from radmesh.evaluate.vqa import VqaScorer, load_vqa

__all__ = ["CLIP_AZIMUTHS", "CLIP_ELEVATIONS", "ClipScorer", "RunRecord", "ViewCameras", "VqaScorer",
           "batch_table", "before_after", "clip_views", "edge_length_metrics", "evaluate", "evaluate_mesh",
           "evaluate_run", "evolution_strip", "face_quality_stats", "face_quality_values", "growth_metrics",
           "load_clip", "load_run_dir", "load_vqa", "orbit_cameras", "plot_log", "read_log", "read_mesh",
           "sample_surface", "selected_area", "shade_views", "surface_distance", "table_rows",
           "topology_metrics", "turntable_grid", "unselected_drift", "write_report"]

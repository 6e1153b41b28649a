from radmesh.run.types import EpochInfo, Snapshot, load_snapshot  # noqa: F401

"""The RADmesh viewer (``radmesh-viewer``): polyscope panels over ``radmesh.session``."""

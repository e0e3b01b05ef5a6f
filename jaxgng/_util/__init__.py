"""Internal helpers that import no other jaxgng package: the Open3D loader, far-coordinate
origins, space-filling curves, point geometry, progress callbacks, the test data folder."""

"""Reference surfaces: meshes with the topology of the parameter domain and a chart, by
kind (the registry SURFACES: periodic rectangle, sphere, ellipsoid, torus, gmsh mesh file),
their mesh generators and mesh files with the checks they get.

The registry sizes a scene's mesh without building it (the input limits); dolfinx is
imported only when a mesh is built.
"""
from run.surfaces.registry import SURFACES, SurfaceKind  # noqa: F401
from run.surfaces.closed import ClosedSurface, closed_surface  # noqa: F401
from run.surfaces.periodic import ReferenceSurface, periodic_rectangle  # noqa: F401

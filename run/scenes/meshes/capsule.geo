// A capsule (a cylinder of radius 0.6 and length 1.2 with hemispherical caps), the surface
// only: the shape a vesicle of reduced volume ~0.87 starts from in run/scenes/mesh_file.toml.
// Made with gmsh 4.8 (Debian 12):
//   gmsh -2 capsule.geo -format msh41 -o capsule.msh
//   gmsh -2 capsule.geo -format msh41 -order 2 -o capsule_p2.msh   (curved 6-node triangles)
// (gaugeflow reads the ASCII .msh; gmsh itself is not needed to run it.)
SetFactory("OpenCASCADE");
R = 0.6;
L = 1.2;
Cylinder(1) = {0, 0, -L/2, 0, 0, L, R};
Sphere(2) = {0, 0, -L/2, R};
Sphere(3) = {0, 0, L/2, R};
BooleanUnion{ Volume{1}; Delete; }{ Volume{2, 3}; Delete; }
Mesh.MeshSizeMin = 0.12;
Mesh.MeshSizeMax = 0.12;
Mesh.Binary = 0;
Physical Surface("membrane") = Surface{:};

"""The mesh-file checks (run.surfaces.meshcheck, run.surfaces.gmsh, read through
run.surfaces.meshes.read_msh and the scene's checks) on small synthetic meshes written to
tmp_path: a closed surface passes and every defect is refused with a message that names it
and where it is (the file's node or element number, or the line). Fast: nothing is built.

What would break these: a check that is dropped or reordered (the message of a more general
defect would appear), a reader that accepts what it cannot use (a silently ignored node,
quadrangle or binary block), a special file read without the checks (a FIFO would block).
"""
from __future__ import annotations

import os

import numpy as np
import pytest

import meshfiles as mf
from run.process.errors import InputError
from run.scene.checks import validate
from run.surfaces import meshcheck, meshes
from run.surfaces.meshcheck import MeshError


def write(tmp_path, text, name="m.msh", mode="w"):
    path = tmp_path / name
    with open(path, mode) as fh:
        fh.write(text)
    return path


def refused(tmp_path, text, *words, mode="w"):
    """read_msh of the text refuses it with a message holding ``words``."""
    path = write(tmp_path, text, mode=mode)
    with pytest.raises(MeshError) as e:
        meshes.read_msh(path, name="m.msh")
    msg = str(e.value)
    assert msg.startswith("mesh file m.msh: "), msg
    for w in words:
        assert w in msg, (w, msg)
    assert "\n" not in msg and len(msg) < 1000
    return msg


# -- closed surfaces pass -------------------------------------------------------------------
@pytest.mark.parametrize("writer", [mf.msh2, mf.msh4], ids=["msh2", "msh4"])
def test_a_tetrahedron_surface_passes(writer, tmp_path):
    p, c = meshes.read_msh(write(tmp_path, writer(mf.TET_P, mf.TET_C)))
    assert p.shape == (4, 3) and c.shape == (4, 3)
    facts = meshcheck.check_surface(p, c)
    assert facts.euler_characteristic == 2 and facts.triangles == 4
    assert facts.min_angle == pytest.approx(60.0)


def test_an_inward_oriented_surface_passes_and_is_turned_outward(tmp_path):
    inward = mf.TET_C[:, [0, 2, 1]]
    p, c = meshes.read_msh(write(tmp_path, mf.msh2(mf.TET_P, inward)))
    assert meshes.signed_volume(p, c) < 0
    assert meshes.signed_volume(*meshes.orient_outward(p, c)) > 0


def test_curved_triangles_pass_in_dolfinx_order(tmp_path):
    p, c_gmsh = mf.icosphere_p2_gmsh_order(1)
    q, c = meshes.read_msh(write(tmp_path, mf.msh4(p, c_gmsh)))
    ref_p, ref_c = meshes.icosphere(1, 2)
    assert c.shape[1] == 6 and np.allclose(q[c], ref_p[ref_c])


@pytest.mark.parametrize("make,chi", [
    (lambda: meshes.icosphere(2), 2), (lambda: meshes.icosphere(1, 2), 2),
    (lambda: meshes.torus(2.0, 1.0, 24, 12), 0), (lambda: meshes.torus(2.0, 1.0, 24, 12, 2), 0),
    (lambda: meshes.ellipsoid([1, 1, 1.5], 2), 2)],
    ids=["sphere", "sphere-p2", "torus", "torus-p2", "ellipsoid"])
def test_the_generated_surfaces_pass(make, chi):
    p, c = make()
    assert meshcheck.check_surface(p, c).euler_characteristic == chi


def test_the_shipped_mesh_files_pass():
    for name in ("capsule.msh", "capsule_p2.msh"):
        path = os.path.join(os.path.dirname(__file__), "..", "run", "scenes", "meshes", name)
        p, c = meshes.read_msh(path)
        facts = meshcheck.check_surface(p, c)
        assert facts.euler_characteristic == 2 and facts.min_angle > 20


def test_components_of_a_graph():
    """The hooking/pointer-jumping labels against a plain search on random graphs."""
    rng = np.random.default_rng(0)
    for n, m in ((1, 0), (10, 3), (200, 150), (500, 499)):
        a, b = rng.integers(0, n, m), rng.integers(0, n, m)
        labels = meshcheck._components(n, a, b)
        adj = {i: set() for i in range(n)}
        for x, y in zip(a, b):
            adj[int(x)].add(int(y))
            adj[int(y)].add(int(x))
        seen, comps = set(), 0
        for i in range(n):
            if i in seen:
                continue
            comps += 1
            stack = [i]
            while stack:
                v = stack.pop()
                if v not in seen:
                    seen.add(v)
                    stack.extend(adj[v] - seen)
        assert len(np.unique(labels)) == comps
        assert all(labels[x] == labels[y] for x, y in zip(a, b))


# -- the topology -----------------------------------------------------------------------------
def test_an_open_disc_is_refused_with_its_boundary(tmp_path):
    refused(tmp_path, mf.msh2(mf.TET_P, mf.TET_C[:3]), "3 edges in one triangle only",
            "boundary edges", "not closed", "the edge from node", "element")


def test_two_disjoint_spheres_are_refused(tmp_path):
    refused(tmp_path, mf.msh2(*mf.two_tets()), "2 separate closed surfaces", "4, 4 triangles",
            "element 5", "(6, 1, 1)")


def test_a_non_manifold_edge_is_refused(tmp_path):
    refused(tmp_path, mf.msh2(*mf.fin()), "1 edge in more than two triangles",
            "the edge from node 1 (1, 0, 0) to node 3 (0, 1, 0)")


def test_a_non_manifold_vertex_is_refused(tmp_path):
    refused(tmp_path, mf.msh2(*mf.bowtie()), "not a manifold at node 1 (1, 1, 1)",
            "2 separate fans")


@pytest.mark.parametrize("k", [0, 5])
def test_a_flipped_triangle_is_named(k, tmp_path):
    refused(tmp_path, mf.msh2(mf.OCT_P, mf.flipped(mf.OCT_C, k)), "not consistently oriented",
            f"element {k + 1} is flipped", "3 edges")


def test_a_duplicate_triangle_is_refused(tmp_path):
    c = np.vstack([mf.TET_C, mf.TET_C[2][[1, 0, 2]]])
    refused(tmp_path, mf.msh2(mf.TET_P, c), "element 3 and element 5 are the same triangle")


def test_a_zero_area_triangle_is_refused(tmp_path):
    p = np.vstack([mf.TET_P, 0.5 * (mf.TET_P[0] + mf.TET_P[1])])
    # the face (0, 1, 2) split at the midpoint 4 of (0, 1), and (0, 1, 4) on a line
    c = np.array([[0, 4, 2], [4, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2], [0, 1, 4]])
    refused(tmp_path, mf.msh2(p, c), "element 6 is degenerate", "zero area")


def test_a_repeated_node_is_refused(tmp_path):
    c = np.vstack([mf.TET_C, [[0, 0, 1]]])
    refused(tmp_path, mf.msh2(mf.TET_P, c), "element 5 is degenerate", "uses a node twice")


# -- the nodes --------------------------------------------------------------------------------
def test_a_nan_coordinate_is_refused(tmp_path):
    text = mf.msh2(mf.TET_P, mf.TET_C).replace("\n3 -1.0 1.0 -1.0\n", "\n3 nan 1.0 -1.0\n")
    refused(tmp_path, text, "node 3 has the coordinates (nan, 1, -1)", "finite")


def test_an_infinite_coordinate_is_refused_in_msh4(tmp_path):
    text = mf.msh4(mf.TET_P, mf.TET_C).replace("\n-1.0 1.0 -1.0\n", "\n-1.0 1e999 -1.0\n")
    refused(tmp_path, text, "node 3", "inf", "finite")


@pytest.mark.parametrize("writer,line", [(mf.msh2, "2 1.0 -1.0\n"), (mf.msh4, "1.0 -1.0\n")],
                         ids=["msh2", "msh4"])
def test_two_coordinates_are_refused(writer, line, tmp_path):
    text = writer(mf.TET_P, mf.TET_C)
    full = "2 1.0 -1.0 -1.0\n" if writer is mf.msh2 else "1.0 -1.0 -1.0\n"
    text = text.replace(full, line, 1)
    refused(tmp_path, text, "2 coordinates, not three")


def test_a_missing_node_is_refused(tmp_path):
    text = mf.msh2(mf.TET_P, mf.TET_C).replace("2 2 1 1 1 4 2", "2 2 1 1 1 99 2")
    refused(tmp_path, text, "element 2 refers to node 99", "$Nodes does not define")


def test_a_non_integer_index_is_refused(tmp_path):
    text = mf.msh2(mf.TET_P, mf.TET_C).replace("2 2 1 1 1 4 2", "2 2 1 1 1 4.5 2")
    refused(tmp_path, text, "'4.5' is not an integer", "line 14 (an element)")


def test_a_node_defined_twice_is_refused(tmp_path):
    refused(tmp_path, mf.msh2(mf.TET_P, mf.TET_C, tags=[1, 2, 3, 3]), "defines node 3 twice")


def test_quadrangles_are_refused(tmp_path):
    text = mf.msh2(mf.TET_P, mf.TET_C).replace("$EndElements", "5 3 2 1 1 1 2 3 4\n$EndElements")
    text = text.replace("$Elements\n4\n", "$Elements\n5\n")
    refused(tmp_path, text, "1 surface element of gmsh type 3 (4-node quadrangles)")


@pytest.mark.parametrize("cut,words", [
    ("$EndNodes", ("$Nodes", "no $EndNodes")),
    ("4 -1.0 -1.0 1.0\n", ("$Nodes ends", "shorter than its counts")),
], ids=["no-end", "short"])
def test_a_truncated_file_is_refused(cut, words, tmp_path):
    text = mf.msh2(mf.TET_P, mf.TET_C).replace(cut, "")
    refused(tmp_path, text, *words)


# -- the scale --------------------------------------------------------------------------------
@pytest.mark.parametrize("scale,words", [(1e6, ("measures 2e+06", "between 0.002 and 2000")),
                                          (1e-5, ("measures 2e-05",))], ids=["huge", "tiny"])
def test_a_mesh_out_of_scale_is_refused(scale, words, tmp_path):
    refused(tmp_path, mf.msh2(scale * mf.TET_P, mf.TET_C), *words)


def test_a_mesh_far_from_the_origin_is_refused(tmp_path):
    refused(tmp_path, mf.msh2(mf.TET_P + 1e5, mf.TET_C), "from the origin", "centre it")


# -- the file ----------------------------------------------------------------------------------
def test_special_files_are_refused_without_blocking(tmp_path):
    fifo = tmp_path / "fifo.msh"
    os.mkfifo(fifo)
    for path, words in ((fifo, "not a regular file"), ("/dev/zero", "not a regular file"),
                        (tmp_path, "is a folder"), (tmp_path / "nope.msh", "No such file")):
        with pytest.raises(MeshError, match=words):
            meshes.read_msh(path)


def test_the_size_bound(tmp_path):
    path = write(tmp_path, mf.msh2(mf.TET_P, mf.TET_C))
    with pytest.raises(MeshError, match="more than limits.max_mesh_bytes = 100"):
        meshes.read_msh(path, max_bytes=100)
    assert len(meshes.read_msh(path, max_bytes=10_000)[0]) == 4


@pytest.mark.parametrize("data,words", [
    (b"$MeshFormat\n4.1 1 8\n\x01\x00\x00\x00" + b"\x00" * 64, "a binary gmsh file"),
    (b"\x89HDF\r\n\x1a\n" + b"\x00" * 64, "HDF5"),
    (b"\x00" * 80 + (1).to_bytes(4, "little") + b"\x00" * 50, "a binary STL file"),
    (b"$MeshFormat\n\xff\xfejunk", "not text (byte 12"),
    ("solid s\nfacet normal 0 0 1\nendsolid s\n".encode(), "an ASCII STL file"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n".encode(), "a Wavefront OBJ file"),
    (b"", "is empty"),
], ids=["gmsh-binary", "hdf5", "stl-binary", "not-utf8", "stl-ascii", "obj", "empty"])
def test_binary_and_other_formats_are_named(data, words, tmp_path):
    msg = refused(tmp_path, data, words, mode="wb")
    if words != "is empty":
        assert "ASCII" in msg or "gmsh" in msg


def test_a_changed_file_is_read_and_checked_again(tmp_path):
    path = write(tmp_path, mf.msh2(mf.TET_P, mf.TET_C))
    meshes.read_msh(path)
    write(tmp_path, mf.msh2(mf.TET_P, mf.TET_C[:3]) + "\n\n")    # another size: not the cache
    with pytest.raises(MeshError, match="boundary edges"):
        meshes.read_msh(path)


# -- the scene's checks ----------------------------------------------------------------------------
def mesh_scene(path, **sections):
    data = {"surface": {"kind": "mesh", "file": str(path)}, "field": {"kind": "none"},
            "energy": {"kappa": 1.0}, "flow": {"motion": "normal"}}
    for sec, table in sections.items():
        data.setdefault(sec, {}).update(table)
    return validate(data)


def test_a_mesh_already_degenerate_at_t0_is_refused_where_it_moves(tmp_path):
    path = write(tmp_path, mf.msh2(*mf.sliver_octahedron()))
    with pytest.raises(InputError) as e:
        mesh_scene(path)
    msg = str(e.value)
    assert "already degenerate at t = 0" in msg and "output.min_angle = 1" in msg, msg
    assert "0.405 degrees" in msg and "(66.67, 0.3333, 0.3333)" in msg
    mesh_scene(path, output={"min_angle": 0.2})                     # a lower bound: accepted
    mesh_scene(path, field={"kind": "scalar"}, energy={"kappa": 0.0, "K": 1.0},
               flow={"motion": "none"})                               # a fixed surface: accepted


def test_curved_triangles_with_refinement_name_both_keys(tmp_path):
    p, c = mf.icosphere_p2_gmsh_order(1)
    path = write(tmp_path, mf.msh4(p, c))
    with pytest.raises(InputError) as e:
        mesh_scene(path, surface={"geometry_degree": 2, "refinement": 1})
    assert "surface.refinement = 1 with surface.geometry_degree = 2" in str(e.value)
    assert mesh_scene(path, surface={"geometry_degree": 1, "refinement": 1}).nodes > 0
    path3 = write(tmp_path, mf.msh2(mf.TET_P, mf.TET_C), "tet.msh")
    with pytest.raises(InputError, match="needs 6-node triangles"):
        mesh_scene(path3, surface={"geometry_degree": 2})


def test_the_scene_raises_the_size_bound(tmp_path):
    path = write(tmp_path, mf.msh2(mf.TET_P, mf.TET_C))
    with pytest.raises(InputError, match="limits.max_mesh_bytes = 100 "):
        mesh_scene(path, limits={"max_mesh_bytes": 100})
    assert mesh_scene(path, limits={"max_mesh_bytes": 1 << 20}).limits.max_mesh_bytes == 1 << 20


def test_a_torus_of_absurd_radii_names_its_radii():
    data = {"surface": {"kind": "torus", "radii": [1000.0, 0.001]}}
    with pytest.raises(InputError) as e:
        validate(data)
    msg = str(e.value)
    assert msg.startswith("surface.radii = [1000, 0.001] (R/r = 1e+06") and \
        "limits.max_unknowns" in msg, msg


@pytest.mark.parametrize("edit,words", [
    (("2 2 2 1 1 1 4 2", "2 2 2 1 1 1 4" + "9" * 30 + " 2"), ("too large a number", "line 14")),
    (("\n4\n1 1.0 1.0 1.0\n2 1.0 -1.0 -1.0\n3 -1.0 1.0 -1.0\n4 -1.0 -1.0 1.0\n", "\n0\n"),
     ("has no nodes",)),
], ids=["huge-number", "no-nodes"])
def test_numbers_beyond_64_bits_and_no_nodes(edit, words, tmp_path):
    text = mf.msh2(mf.TET_P, mf.TET_C)
    assert edit[0] in text
    refused(tmp_path, text.replace(*edit), *words)

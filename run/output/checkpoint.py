"""checkpoint.npz: the state a run continues from (``python3 -m run --restart OUT``).

One numpy .npz file in the output folder (docs/checkpoint.md), written atomically (a hidden
temporary file, fsync, rename, fsync of the folder), so a full disk or a kill during the
write leaves the previous checkpoint as it was:

* ``header``: JSON (UTF-8 bytes): format and gaugeflow version, the scene (as summary.json
  has it) and its fingerprint without the keys a restart may change (RESTART_KEYS), the
  mesh's fingerprint, the number of ranks, t, the step number, the number of energy.csv rows,
  the time loop's and the stepper's scalars, the constraints' reference values, the
  snapshots' bookkeeping;
* ``keys``: (N, 2) int64, one row per node of the state's Lagrange space, sorted: the
  mesh's original input node indices of the mesh entity the node belongs to ((a, a) for a
  vertex, (a, b), a < b, for an edge or an interval's interior) -- the same on any number of
  ranks and any partition;
* ``vec.NAME``: (N, bs) float64, the vectors in the order of ``keys``: ``y`` (the state),
  the scheme's history (``bdf_work1`` ...; ``theta_X0``, ``theta_prev``), where the
  preconditioner was assembled (``P_x``, ``P_xdot``);
* ``snap.I.NAME``: the gathered arrays of snapshot I (for the pictures of the whole run).
"""
from __future__ import annotations

import copy
import hashlib
import io
import json
import zipfile
from pathlib import Path

import numpy as np

from run.process.errors import InputError

NAME = "checkpoint.npz"
FORMAT = "gaugeflow-checkpoint"
FORMAT_VERSION = 1

#: scene keys a restart may change (everything else must be the checkpoint's)
RESTART_KEYS = {("time", "t_end"), ("time", "limit"), ("output", "times"),
                ("output", "checkpoint_every"), ("output", "checkpoint_minutes"),
                ("output", "progress"), ("output", "plots"), ("limits", "max_steps")}


def gaugeflow_version() -> str:
    import tomllib
    with open(Path(__file__).resolve().parents[2] / "pyproject.toml", "rb") as fh:
        return tomllib.load(fh)["project"]["version"]


def _digest(obj) -> str:
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def fixed_part(scene_dict: dict) -> dict:
    d = copy.deepcopy(scene_dict)
    for sec, key in RESTART_KEYS:
        d.get(sec, {}).pop(key, None)
    return d


def scene_fingerprint(scene) -> str:
    """A digest of the scene without the keys a restart may change."""
    return _digest(fixed_part(scene.as_dict()))


def scene_differences(old: dict, new: dict) -> list[str]:
    """The keys (section.key) of the fixed part that differ between two scene dicts."""
    a, b = fixed_part(old), fixed_part(new)
    out = []
    for sec in sorted(set(a) | set(b)):
        ta, tb = a.get(sec, {}), b.get(sec, {})
        for k in sorted(set(ta) | set(tb)):
            if ta.get(k) != tb.get(k):
                out.append(f"{sec}.{k}" if isinstance(ta, dict) else sec)
    return out


# -- the nodes, by the mesh's input indices ------------------------------------------------------
#: cell-local dof -> the local vertices of the entity it belongs to (DOLFINx/basix order)
LAYOUT = {("interval", 1): [(0,), (1,)], ("interval", 2): [(0,), (1,), (0, 1)],
          ("triangle", 1): [(0,), (1,), (2,)],
          ("triangle", 2): [(0,), (1,), (2,), (1, 2), (0, 2), (0, 1)]}


def node_keys(V, mesh, degree: int) -> np.ndarray:
    """(nnodes local, 2) int64 keys of V's nodes (owned + ghost), see the module doc."""
    from run.process import compat
    tdim = mesh.topology.dim
    cell = "interval" if tdim == 1 else "triangle"
    ncell = compat.num_cells_local(mesh, ghosts=True)
    gdm = compat.geometry_dofmap(mesh)[:ncell]
    inp = np.asarray(mesh.geometry.input_global_indices, dtype=np.int64)
    verts = inp[gdm[:, :tdim + 1]]
    im = V.dofmap.index_map
    n = im.size_local + im.num_ghosts
    keys = np.full((n, 2), -1, dtype=np.int64)
    layout = LAYOUT[(cell, degree)]
    dofs = np.array([compat.cell_dofs(V, c) for c in range(ncell)], dtype=np.int64)
    for j, ent in enumerate(layout):
        v = np.sort(verts[:, list(ent)], axis=1)
        keys[dofs[:, j], 0] = v[:, 0]
        keys[dofs[:, j], 1] = v[:, -1]
    if (keys < 0).any():
        raise RuntimeError("a node of the state space belongs to no local cell")
    return keys


def _key1(keys: np.ndarray, base: int) -> np.ndarray:
    return keys[:, 0] * base + keys[:, 1]


def mesh_fingerprint(mesh) -> str:
    """Collective: a digest of the input mesh (node coordinates by input index, cells by
    original index in input node indices), the same on any number of ranks."""
    from run.process import compat
    comm = mesh.comm
    ncell = compat.num_cells_local(mesh)
    gdm = compat.geometry_dofmap(mesh)[:ncell]
    inp = np.asarray(mesh.geometry.input_global_indices, dtype=np.int64)
    orig = compat.original_cell_index(mesh)[:ncell]
    nodes = comm.gather((inp, np.asarray(mesh.geometry.x)), root=0)
    cells = comm.gather((np.asarray(orig, dtype=np.int64), inp[gdm]), root=0)
    digest = None
    if comm.rank == 0:
        idx = np.concatenate([a for a, _ in nodes])
        x = np.concatenate([b for _, b in nodes])
        order = np.unique(idx, return_index=True)[1]
        ci = np.concatenate([a for a, _ in cells])
        cv = np.concatenate([b for _, b in cells])
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(idx[order]).tobytes())
        h.update(np.ascontiguousarray(x[order]).tobytes())
        h.update(np.ascontiguousarray(cv[np.argsort(ci)]).tobytes())
        digest = h.hexdigest()[:16]
    return comm.bcast(digest, root=0)


# -- writing ----------------------------------------------------------------------------------
def write(folder, comm, header: dict, keys: np.ndarray, vecs: dict, bs: int,
          extra: dict | None = None) -> bool:
    """Collective: gather the owned rows of every vector (PETSc Vecs of y's layout) with their
    keys to rank 0, which writes the file atomically. ``extra`` (rank 0): more arrays.
    Returns False (rank 0; the failure recorded in the folder) if it could not be written."""
    n_owned = None
    local = {}
    for name, v in vecs.items():
        a = np.array(v.getArray(readonly=True)).reshape(-1, bs)
        n_owned = len(a)
        local[name] = a
    n_owned = n_owned if n_owned is not None else 0
    data = comm.gather((keys[:n_owned], local), root=0)
    if comm.rank != 0:
        return True
    allkeys = np.concatenate([k for k, _ in data])
    base = int(allkeys.max()) + 1 if len(allkeys) else 1
    order = np.argsort(_key1(allkeys, base), kind="stable")
    arrays = {"keys": allkeys[order]}
    for name in local:
        arrays[f"vec.{name}"] = np.concatenate([d[name] for _, d in data])[order]
    arrays.update(extra or {})
    arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    return _atomic_npz(folder, arrays)


def _atomic_npz(folder, arrays: dict) -> bool:
    buf = io.BytesIO()       # (zipped in memory: a zip file cut by a full disk raises
    np.savez(buf, **arrays)  # again when it is garbage-collected)
    return folder.atomic(NAME, lambda fh: fh.write(buf.getbuffer()), binary=True,
                         durable=True)


# -- reading ----------------------------------------------------------------------------------
def read(out: Path) -> tuple[dict, dict]:
    """(header, arrays) of OUT/checkpoint.npz; InputError with one line if there is none or it
    cannot be read."""
    out = Path(out)
    path = out / NAME
    if not out.is_dir():
        what = "is a file, not a folder" if out.exists() else "no such folder"
        raise InputError(f"--restart {out}: {what}; give the output folder of the run "
                         "to continue")
    if not path.is_file():
        why = "it holds no run" if not (out / "summary.json").exists() else \
            "the run wrote none (it stopped before its first checkpoint, or ran with " \
            "output.checkpoint_every = 0)"
        raise InputError(f"--restart {out}: there is no {NAME} in the folder ({why}); run "
                         "the scene again instead")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        header = json.loads(bytes(arrays.pop("header")).decode())
        if header.get("format") != FORMAT:
            raise ValueError("not a gaugeflow checkpoint")
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError,
            UnicodeDecodeError) as e:
        raise InputError(f"--restart {out}: {path} cannot be read ({type(e).__name__}: "
                         f"{str(e)[:120]}); it is damaged: run the scene again") from None
    if header.get("format_version") != FORMAT_VERSION:
        raise InputError(f"--restart {out}: {NAME} has format version "
                         f"{header.get('format_version')}, this gaugeflow reads "
                         f"{FORMAT_VERSION}; continue it with the gaugeflow that wrote it")
    return header, arrays


def check_compatible(header: dict, scene, out) -> None:
    """Refuse a checkpoint of another gaugeflow version or another scene (one line)."""
    v = gaugeflow_version()
    if header.get("gaugeflow") != v:
        raise InputError(f"--restart {out}: the checkpoint was written by gaugeflow "
                         f"{header.get('gaugeflow')}, this is {v}; continue it with that "
                         "version (a step sequence is only reproduced by the same code)")
    if header.get("scene_fingerprint") != scene_fingerprint(scene):
        diff = scene_differences(header["scene"], scene.as_dict())
        allowed = ", ".join(f"{s}.{k}" for s, k in sorted(RESTART_KEYS))
        raise InputError(f"--restart {out}: the scene differs from the checkpoint's in "
                         f"{', '.join(diff[:4]) or 'its content'}"
                         f"{' ...' if len(diff) > 4 else ''}; a restart may change only "
                         f"{allowed}")


def local_rows(arrays: dict, keys: np.ndarray, out) -> dict:
    """The checkpoint's vectors at this rank's nodes (keys: (nnodes, 2), owned first):
    {name: (nnodes, bs)}; InputError if a node is missing (a different mesh)."""
    ck = arrays["keys"]
    base = int(max(ck.max(initial=0), keys.max(initial=0))) + 1
    k1, mine = _key1(ck, base), _key1(keys, base)
    pos = np.searchsorted(k1, mine)
    pos = np.minimum(pos, len(k1) - 1)
    if len(k1) == 0 or not np.array_equal(k1[pos], mine):
        raise InputError(f"--restart {out}: the checkpoint's nodes are not this mesh's; "
                         "it belongs to another mesh")
    return {k[4:]: v[pos] for k, v in arrays.items() if k.startswith("vec.")}

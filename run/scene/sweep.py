"""Sweep files of run.batch: one scene, overrides for every member ([set]), the values to vary
([vary], every combination is a member) and listed members ([[member]]), checked before
anything runs (README "Batch runs"). Member names are letters, digits and _ . + = - only:
they name the member's folder inside the batch folder."""
from __future__ import annotations

import itertools
import math
import re
from pathlib import Path

from run.process.errors import InputError
from run.scene.files import load, parse_toml, read_text
from run.scene.tomltext import show, toml_value

MAX_MEMBERS = 10_000
NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.+=-]{0,99}$")


def _flatten(d: dict, prefix: str = "", depth: int = 0) -> dict:
    if depth > 3:
        raise InputError(f"sweep: [{prefix}] is nested too deeply (keys are section.name)")
    out = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.update(_flatten(v, key, depth + 1))
        else:
            out[key] = v
    return out


def _slug(key: str, v) -> str:
    name = key.split(".")[-1]
    text = "x".join(str(x) for x in v) if isinstance(v, list) else \
        (toml_value(v) if isinstance(v, bool) else str(v))
    s = re.sub(r"[^A-Za-z0-9_.+=-]", "-", f"{name}={text}")
    if len(s) > 60:   # long values (expressions): keep a readable start and a unique tail
        import hashlib
        s = s[:48] + "-" + hashlib.sha1(s.encode()).hexdigest()[:8]
    return s


def _table(data, key, path) -> dict:
    v = data.get(key, {})
    if not isinstance(v, dict):
        raise InputError(f"sweep {path}: {key} = {show(v)} must be a table of "
                         f"\"section.key\" = value entries, e.g. [{key}] \"energy.K\" = 0.1")
    return v


def load_sweep(path: Path):
    """(scene path, common overrides, [(member name, overrides)]); raises InputError."""
    path = Path(path)
    data = parse_toml(read_text(path, "sweep"), path)
    unknown = set(data) - {"scene", "set", "vary", "description", "member"}
    if unknown:
        raise InputError(f"sweep {path}: unknown keys {sorted(unknown)} (allowed: scene, set, "
                         "vary, member, description)")
    if not isinstance(data.get("scene"), str):
        raise InputError(f"sweep {path}: 'scene' must name a scene file (relative to the sweep)")
    scene = (path.parent / data["scene"]).resolve()
    common = [f"{k}={toml_value(v)}" for k, v in _flatten(_table(data, "set", path)).items()]
    vary = _flatten(_table(data, "vary", path))
    for k, vals in vary.items():
        if not isinstance(vals, list) or not vals:
            raise InputError(f"sweep {path}: vary.{k} = {show(vals)} must be a non-empty list "
                             "of values")
    keys = list(vary)
    listed = data.get("member", [{}])
    if not isinstance(listed, list) or not all(isinstance(m, dict) for m in listed):
        raise InputError(f"sweep {path}: [[member]] entries must be tables with name and set")
    n = len(listed) * math.prod(len(vary[k]) for k in keys)
    if n > MAX_MEMBERS:
        raise InputError(f"sweep {path} has {n} members (at most {MAX_MEMBERS}); split it")
    members, seen = [], set()
    for m in listed:
        extra = set(m) - {"name", "set"}
        if extra:
            raise InputError(f"sweep {path}: unknown keys {sorted(extra)} in a [[member]] "
                             "(allowed: name, set)")
        if "name" in m and not (isinstance(m["name"], str) and NAME.match(m["name"])):
            raise InputError(f"sweep {path}: member name {show(m['name'])} must be 1-100 "
                             "letters, digits and _ . + = - (it names the member's folder "
                             "inside the batch folder)")
        base = [f"{k}={toml_value(v)}" for k, v in _flatten(_table(m, "set", path)).items()]
        for combo in itertools.product(*(vary[k] for k in keys)):
            parts = ([m["name"]] if "name" in m else []) + [_slug(k, v) for k, v in
                                                            zip(keys, combo)]
            name = "_".join(parts) or "run"
            if name in seen:
                raise InputError(f"sweep {path}: two members are both named {name!r}")
            seen.add(name)
            members.append((name, base + [f"{k}={toml_value(v)}" for k, v in zip(keys, combo)]))
    return scene, common, members


def check_members(path, scene_path, common, members, extra) -> list:
    """Every member's validated scene, before anything runs; a bad one is a bad sweep."""
    scenes = []
    for name, overrides in members:
        try:
            scenes.append(load(scene_path, common + overrides + extra))
        except InputError as e:
            raise InputError(f"sweep {path}, member {name!r}: {e}") from None
    return scenes



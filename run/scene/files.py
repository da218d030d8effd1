"""Scene and sweep files: the text (a bounded regular UTF-8 file), the TOML, and the --set
overrides, before validation (run.scene.checks)."""
from __future__ import annotations

import tomllib
from pathlib import Path

from run.process.boundedfile import Refused, read_bounded
from run.process.errors import InputError
from run.scene.schema import MAX_SCENE_BYTES, SCHEMA
from run.scene.tomltext import abbreviate

REQUIRED_SECTIONS = ("surface",)


def parse_value(text: str):
    """TOML value, or the plain string where the text is not TOML."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text
    except RecursionError:
        raise InputError(f"--set value {abbreviate(text, 40)!r} is nested too deeply") from None


def apply_override(data: dict, assignment: str):
    """``--set section.key=value`` (or terms.NAME.coefficient=value) into the TOML tables."""
    if not isinstance(assignment, str) or "=" not in assignment:
        raise InputError(f"--set {abbreviate(str(assignment), 60)!r}: expected key=value, "
                         "e.g. flow.gauge=upper")
    key, text = assignment.split("=", 1)
    key = key.strip()
    parts = key.split(".")
    if len(parts) == 3 and parts[0] == "terms" and all(parts):
        t = data.setdefault("terms", {})
        if not isinstance(t, dict) or not isinstance(t.setdefault(parts[1], {}), dict):
            raise InputError(f"--set {key!r}: terms.{parts[1]} is not a table in the scene")
        t[parts[1]][parts[2]] = parse_value(text.strip())
        return
    if len(parts) != 2 or not all(parts):
        raise InputError(f"--set {abbreviate(key, 60)!r}: keys look like section.name, e.g. "
                         f"energy.K (sections: {', '.join(SCHEMA)})")
    sec, name = parts
    data.setdefault(sec, {})
    if not isinstance(data[sec], dict):
        raise InputError(f"--set {key!r}: {sec!r} is not a table in the scene")
    data[sec][name] = parse_value(text.strip())


def read_text(path: Path, what: str = "scene") -> str:
    """The text of a scene or sweep file: a regular file of at most MAX_SCENE_BYTES, UTF-8."""
    try:
        raw = read_bounded(path, MAX_SCENE_BYTES)
    except Refused as r:
        name = f"{what} {str(path)!r}"
        raise InputError({
            "folder": f"{name} is a folder, not a TOML file",
            "special": f"{name} is not a regular file (a device, pipe or socket); give a TOML "
                       "file",
            "too-large": f"{name} has {r.size} bytes; {what} files are at most "
                         f"{MAX_SCENE_BYTES >> 10} kB (the shipped ones have ~2 kB)",
            "grew": f"{name} is larger than {MAX_SCENE_BYTES >> 10} kB",
        }.get(r.kind, f"cannot read {name}: {r.detail}")) from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise InputError(f"{what} {str(path)!r} is not UTF-8 text (byte {e.start}: "
                         f"{raw[e.start:e.start + 1]!r}); TOML files are UTF-8") from None


def parse_toml(text: str, path) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{path}: malformed TOML: {e}") from None
    except RecursionError:
        raise InputError(f"{path}: the TOML is nested too deeply") from None


def load(path: str | Path, overrides=()):
    """A scene file with --set overrides, validated (a run.scene.Scene). The file must name
    its surface (a [surface] table): an empty or unrelated TOML file is not silently run with
    defaults."""
    from run.scene.checks import validate
    path = Path(path)
    data = parse_toml(read_text(path), path)
    empty = not data
    for a in overrides:
        apply_override(data, a)
    missing = [s for s in REQUIRED_SECTIONS if s not in data]
    if missing:
        what = "is empty" if empty else f"has no [{missing[0]}] table"
        raise InputError(f"scene {str(path)!r} {what}: a scene must at least say which "
                         "surface it runs on ([surface] with kind = ...; see "
                         "run/scenes/flat_twist_1d.toml)")
    return validate(data, base=path.resolve().parent)

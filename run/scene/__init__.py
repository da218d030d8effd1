"""Scene input: the schema of the keys (schema), the expressions of initial data
(expressions), values shown as TOML text in messages (tomltext), reading a scene file with
--set overrides (files), validating it (checks) into the frozen, typed Scene (scene), and
the sweep files of run.batch (sweep).

Nothing here needs PETSc or dolfinx: a scene is checked completely before they start.
"""
from run.scene.checks import defaults, validate, with_changes  # noqa: F401
from run.scene.files import apply_override, load, parse_toml, parse_value, read_text  # noqa: F401
from run.scene.scene import Scene  # noqa: F401

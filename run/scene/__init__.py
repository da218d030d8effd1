"""Scene input: the schema of the keys (schema), the expressions of initial data
(expressions), values shown as TOML text in messages (tomltext), reading and validating a
scene file with --set overrides (checks).

Nothing here needs PETSc or dolfinx: a scene is checked completely before they start.
"""
from run.scene.checks import (apply_override, defaults, load, parse_toml,  # noqa: F401
                              parse_value, read_text, validate)

"""gaugeflow's scenes, solver, command line and output (python3 -m run SCENE.toml)."""


def bootstrap_script(path: str):
    """For extension scripts run as ``python3 SCRIPT.py``: re-execute the script with the
    system Python (/usr/bin/python3, where the Debian dolfinx lives) if this Python cannot
    import dolfinx. Call it before importing run.api."""
    from run.process.bootstrap import ensure_system_python
    ensure_system_python(script=path)

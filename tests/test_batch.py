"""python3 -m run.batch: one folder per member, a member that fails while running is reported
and the others go on, a bad sweep is rejected before anything runs, a summary table and a
combined energy plot; the same under mpirun -n 2."""
from __future__ import annotations

import csv
import os
import shutil
import subprocess
import sys

import pytest

from run.batch import load_sweep, main

from conftest import ROOT

SWEEP = """
scene = "{scene}"
[set]
"output.vtk" = false
"surface.cells" = [4, 30]
"time.t_end" = 0.01
"time.adaptive" = false
"time.dt" = 1e-3
[vary]
"flow.gauge" = ["material", "upper"]
[[member]]
name = "ok"
[[member]]
name = "bad"
set = {{ "field.initial" = ["y", "0"] }}
"""


def write_sweep(tmp_path):
    p = tmp_path / "sweep.toml"
    p.write_text(SWEEP.format(scene=ROOT / "run/scenes/flat_twist_1d.toml"))
    return p


def test_sweep_members_are_the_product(tmp_path):
    scene, common, members = load_sweep(write_sweep(tmp_path))
    assert [m[0] for m in members] == ["ok_gauge=material", "ok_gauge=upper",
                                       "bad_gauge=material", "bad_gauge=upper"]
    assert 'field.initial=["y", "0"]' in members[2][1]
    assert any(c.startswith("surface.cells=") for c in common)


def check_outputs(out):
    rows = list(csv.DictReader(open(out / "batch.csv")))
    status = {r["member"]: r["status"] for r in rows}
    assert status == {"ok_gauge=material": "completed", "ok_gauge=upper": "completed",
                      "bad_gauge=material": "failed (input)",
                      "bad_gauge=upper": "failed (input)"}
    assert "not periodic" in (out / "batch.md").read_text()
    assert (out / "energies.png").stat().st_size > 10_000
    for m in ("ok_gauge=material", "ok_gauge=upper"):
        assert (out / m / "energy.csv").exists() and (out / m / "summary.json").exists()
    return {r["member"]: r for r in rows}


def test_batch_survives_a_failing_member(tmp_path, capsys):
    out = tmp_path / "out"
    code = main([str(write_sweep(tmp_path)), "--out", str(out), "--set", "time.t_end=0.005"])
    assert code == 3  # not all members completed
    rows = check_outputs(out)
    assert float(rows["ok_gauge=upper"]["final_t"]) == pytest.approx(0.005)
    assert "2/4 completed" in capsys.readouterr().out


def test_batch_under_mpirun_matches_serial(tmp_path):
    mpirun = shutil.which("mpirun")
    if mpirun is None:
        pytest.skip("no mpirun")
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    sweep = write_sweep(tmp_path)
    res = {}
    for n in (1, 2):
        out = tmp_path / f"np{n}"
        cmd = [sys.executable, "-m", "run.batch", str(sweep), "--out", str(out)]
        if n > 1:
            cmd = [mpirun, "--oversubscribe", "-n", "2"] + cmd
        p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
        assert p.returncode == 3, p.stdout + p.stderr
        res[n] = check_outputs(out)
    for m in ("ok_gauge=material", "ok_gauge=upper"):
        e1, e2 = float(res[1][m]["final_energy"]), float(res[2][m]["final_energy"])
        assert abs(e1 - e2) <= 1e-8 * abs(e1)


def test_a_bad_member_rejects_the_whole_sweep_before_anything_runs(tmp_path, capsys):
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(SWEEP.format(scene=ROOT / "run/scenes/flat_twist_1d.toml").replace(
        '"field.initial" = ["y", "0"]', '"energy.K" = -1.0'))
    out = tmp_path / "out"
    assert main([str(sweep), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "member 'bad_gauge=material'" in err and "energy.K = -1.0" in err
    assert not out.exists()   # nothing ran, nothing was written

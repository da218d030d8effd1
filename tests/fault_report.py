"""Write docs/faults.md: every case of tests/test_faults.py with the exit code and the one line
it produced, and the guard it exercises.

    /usr/bin/python3 tests/fault_report.py      # runs the fault tests (about 1.5 min)
"""
from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

# the guards of the cases that are test functions rather than table rows
GUARDS = {
    "test_overwrite_replaces_only_the_previous_runs_files": "outdir.check_path (--overwrite)",
    "test_a_raised_limit_lets_the_run_go": "scene.checks._limits reads [limits]",
    "test_unused_petsc_option_is_reported_not_ignored": "petsc_options.unused_prefixed",
    "test_internal_error_goes_to_a_crash_log": "cli.guarded: crash log",
    "test_missing_scene_and_non_utf8_sweep": "scene.files.read_text (sweep)",
    "test_batch_refuses_a_folder_that_holds_another_batch": "outdir.prepare (batch)",
    "test_signal_stops_a_run_cleanly": "signals + driver.stopping.Synchronizer + output",
    "test_signal_during_a_long_step_ends_it_at_once": "solvers.stepper._ifunction (stop request)",
    "test_second_sigint_during_the_final_writes": "signals.optional + outdir.atomic",
    "test_sigterm_during_form_compilation_and_the_cache_afterwards":
        "signals (set-up) + jitcache",
    "test_killed_compilation_does_not_break_later_runs": "jitcache.compiling",
    "test_sigint_stops_the_whole_batch": "batch.run_members",
    "test_output_folder_that_disappears": "outdir.check + driver.run._finish",
    "test_energy_log_replaced_by_another_program": "outdir.check (inode of energy.csv)",
    "test_batch_member_name_under_mpirun": "scene.sweep.NAME",
    "test_issue21_extension_help_describes_the_extension": "api.main (prog, description)",
    "test_steady_stop_ends_a_run_with_a_huge_t_end": "driver.steady.SteadyWatch",
    "test_stagnating_steps_stop_with_the_cause": "driver.stagnation.Stagnation",
    "test_a_ts_type_override_is_said_and_recorded": "options.scheme_used + driver.run warning",
    "test_compare_writes_to_its_own_default_folder_not_over_a_run":
        "compare: results/compare + outdir.check_compare_out",
    "test_sigterm_during_compilation_ends_the_compiler": "signals (set-up) + process.children",
}
UNCHECKED = [  # cases whose checks are on files, not on an error line
    ("test_closed_stdout_is_not_an_error", "0", "(no line; the run completes)",
     "signals.install (SIGPIPE) + cli.quiet_print"),
    ("test_killed_compilation_does_not_break_later_runs (SIGKILL)", "-9",
     "(killed; summary.json: stopped, kind killed; the rerun completes)",
     "watchdog + jitcache.compiling"),
    ("test_sigkill_mid_run_is_recorded_by_the_watchdog", "-9",
     "(killed; summary.json: stopped, kind killed, t of the last energy.csv row)", "watchdog"),
    ("test_full_disk_stops_cleanly_and_keeps_whole_rows[full-during-snapshot]", "3",
     "gaugeflow: stopped: cannot write .../surface_0001.vtu: No space left on device ...",
     "outdir.atomic + driver.stopping.Synchronizer"),
    ("test_full_disk_stops_cleanly_and_keeps_whole_rows[full-during-energy-csv]", "3",
     "gaugeflow: stopped: cannot write .../energy.csv: No space left on device ...; kept: "
     "energy.csv with N of the N+1 rows", "outdir.AppendLog (cut a partial row)"),
    ("test_full_disk_keeps_the_last_whole_checkpoint", "3",
     "gaugeflow: stopped: ... No space left on device ...; the last whole checkpoint.npz is "
     "kept and a copy of the folder continues from it (--restart)",
     "output.checkpoint (in-memory zip, atomic rename)"),
    ("test_signal_to_mpirun_stops_both_ranks_cleanly[SIGTERM|SIGINT]", "1 (mpirun)",
     "summary.json: stopped, kind signal; energy.csv whole; no temporary files",
     "signals + driver.stopping.Synchronizer on 2 ranks"),
]


def main():
    import test_faults as tf
    guards = {c.id: c.guard for c in tf.BAD + getattr(tf, "ISSUE21_TERMS", [])}
    guards.update({b[0]: b[3] for b in tf.BATCH_BAD})
    with tempfile.TemporaryDirectory() as d:
        report = Path(d) / "report.jsonl"
        p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                            str(ROOT / "tests" / "test_faults.py")], cwd=ROOT,
                           env=dict(os.environ, GAUGEFLOW_FAULT_REPORT=str(report)),
                           capture_output=True, text=True)
        summary = (p.stdout.strip().splitlines() or ["?"])[-1]
        rows = [json.loads(line) for line in report.read_text().splitlines()]
    L = ["# Bad inputs and faults (tests/test_faults.py)", "",
         f"Made by `python3 tests/fault_report.py` on {platform.node()}, Debian "
         f"{Path('/etc/debian_version').read_text().strip()}: {summary}.", "",
         "Each case runs the real entry point in an empty working directory. Exit codes: 1 "
         "internal error, 2 bad input, 3 stopped early, 128+n stopped by signal n. Every case "
         "also checks: no traceback, nothing outside the output folder, whole files only.", "",
         "| case | guard | exit | summary.json | the one line |", "|---|---|---|---|---|"]
    for r in rows:
        name = r["case"]
        base = name.split("[")[0]
        key = name[name.find("[") + 1:-1] if "[" in name else ""
        guard = guards.get(key) or GUARDS.get(base, "")
        line = r["line"].replace("|", "\\|")
        if len(line) > 230:
            line = line[:210] + " ..."
        L.append(f"| `{name}` | {guard} | {r['code']} | {r['status'] or ''} | {line} |")
    for name, code, what, guard in UNCHECKED:
        L.append(f"| `{name}` | {guard} | {code} | | {what} |")
    (ROOT / "docs" / "faults.md").write_text("\n".join(L) + "\n")
    print(summary)
    print(f"wrote {ROOT / 'docs' / 'faults.md'} ({len(rows) + len(UNCHECKED)} rows)")
    return 0 if p.returncode == 0 else 1


if __name__ == "__main__":
    sys.exit(main())

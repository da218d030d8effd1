"""The output folder: what a run or a batch may write where, written atomically, and what
happens when the disk fills up or the folder disappears while a run writes into it.

Used by every entry point (run, batch, bench, compare) and by the writers of run.output;
standard library only.
"""
from run.outdir.folder import (BATCH_FILES, RUN_FILES, AppendLog,  # noqa: F401
                               OutputFailure, OutputFolder, atomic_text, atomic_write,
                               check_compare_out, check_path, out_argument, prepare)

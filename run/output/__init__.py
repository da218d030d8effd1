"""What a run writes and draws: energy.csv and summary.json, the ParaView snapshots of the
surface with its field, the pictures, the field's defects, and the file formats they use.

Writers receive the objects they write (the problem, the scene's output settings, the
run's record) and write through run.outdir's OutputFolder; rank 0 writes what every rank
gathered.
"""

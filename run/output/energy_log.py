"""energy.csv: one row per accepted step, written to disk at once, and the energy law of the
whole run (eq:dissipation) that summary.json reports, computed from those rows."""
from __future__ import annotations

from run.outdir import AppendLog
from run.output.formats import csv_line


class EnergyLog:
    """energy.csv through run.outdir's AppendLog (unbuffered, a row cut short by a full disk
    is removed again). ``rows`` keeps every row in memory, so the file can be written again if
    the folder disappears."""

    def __init__(self, folder, columns: list[str], name: str = "energy.csv",
                 resume: list[dict] | None = None):
        """``resume``: the rows before a restart (read_rows); the file continues after them."""
        self.columns = columns
        self.rows: list[dict] = list(resume or [])
        self.name = name
        if resume is None:
            self.file = AppendLog(folder, name)
            self.written = 0     # rows that are on disk
            self.file.write(csv_line(columns, dict(zip(columns, columns))))
        else:
            self.file = AppendLog(folder, name, keep=len(self.text().encode()))
            self.written = len(self.rows)

    @property
    def last(self) -> dict | None:
        return self.rows[-1] if self.rows else None

    def add(self, row: dict):
        self.rows.append(row)
        if self.file.write(csv_line(self.columns, row)):
            self.written = len(self.rows)

    def text(self) -> str:
        return csv_line(self.columns, dict(zip(self.columns, self.columns))) + "".join(
            csv_line(self.columns, r) for r in self.rows)

    def check(self):
        self.file.check()

    def close(self):
        self.file.close()

    def energy_law(self) -> dict:
        return energy_law(self.rows)


def energy_law(rows: list[dict]) -> dict:
    """How well a run satisfies its energy law (eq:dissipation):
    worst_rate_mismatch = max_n |rate_measured - rate_predicted_step| / max |rate|, and
    energy_balance_error = |E_end - E_0 - sum_n tau_n rate_predicted_step| / E_ref with
    E_ref = max(|E_0|, |E_end|, |E_end - E_0|) (energies with Landau terms are negative and
    may pass through 0, where |E_0| alone would be no scale)."""
    if len(rows) < 2:
        return {"worst_rate_mismatch": 0.0, "energy_balance_error": 0.0}
    scale = max(abs(r["rate_predicted"]) for r in rows) or 1.0
    worst = max(abs(r["rate_measured"] - r["rate_predicted_step"]) for r in rows[1:])
    pred = sum(r["dt"] * r["rate_predicted_step"] for r in rows[1:])
    E0, E1 = rows[0]["energy"], rows[-1]["energy"]
    E_ref = max(abs(E0), abs(E1), abs(E1 - E0))
    return {"worst_rate_mismatch": worst / scale,
            "energy_balance_error": abs(E1 - E0 - pred) / E_ref if E_ref else 0.0}


def read_rows(path, columns: list[str], n: int) -> list[dict] | None:
    """The first ``n`` rows of an energy.csv with these columns, as the run logged them
    (floats are written with all their digits, so they are read back exactly), or None if
    the file does not start with them (it was changed, or another run's)."""
    import csv
    try:
        with open(path, newline="") as fh:
            reader = csv.reader(fh)
            if next(reader, None) != columns:
                return None
            rows = []
            for rec in reader:
                if len(rows) == n:
                    break
                if len(rec) != len(columns):
                    return None
                row = {}
                for k, v in zip(columns, rec):
                    if v == "":
                        continue
                    try:
                        row[k] = int(v)
                    except ValueError:
                        row[k] = float(v)
                rows.append(row)
    except (OSError, UnicodeDecodeError, csv.Error, ValueError):
        return None
    return rows if len(rows) == n else None

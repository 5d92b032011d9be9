"""results.csv and results.md of a sweep, rebuilt from its run directories alone.

results.csv: one row per run of the spec (finished or not): what the run is, its status and error, and
every scalar of its metrics.json. results.md: per dataset x config x override values, the mean and the
sample standard deviation over the repeats that finished, for the spec's `table` columns.
"""
from __future__ import annotations

import csv
import io
import statistics

from fgslam.batch.spec import Column, Run, Spec
from fgslam.batch.state import read_json, read_record
from fgslam.rundir import RunDir
from fgslam.runtime.files import write_text

RUN_COLUMNS = ["run", "dataset", "config", "overrides", "repeat", "status", "error", "wall_s"]


def run_row(run: Run) -> dict:
    """A run's row: its status is `not run` until it has a record."""
    record = read_record(run.folder) or {"status": "not run", "error": None, "wall_s": None}
    metrics = read_json(RunDir(run.folder).metrics) if record["status"] == "ok" else None
    row = {"run": run.name, "dataset": run.dataset, "config": run.config, "overrides": run.overrides_text,
           "repeat": run.repeat, "status": record["status"], "error": record["error"], "wall_s": record["wall_s"]}
    for key, value in (metrics or {}).items():
        if not isinstance(value, dict | list):
            row[key] = value
    return row


def write_tables(spec: Spec) -> list[dict]:
    """Write results.csv and results.md into the sweep folder; returns the rows."""
    rows = [run_row(run) for run in spec.runs]
    columns = RUN_COLUMNS + list(dict.fromkeys(key for row in rows for key in row if key not in RUN_COLUMNS))
    text = io.StringIO()
    writer = csv.DictWriter(text, columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    spec.out.mkdir(parents=True, exist_ok=True)
    write_text(spec.out / "results.csv", text.getvalue())
    write_text(spec.out / "results.md", markdown(spec, rows))
    return rows


def _number(value) -> float | None:
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) else None


def _cell(values: list, column: Column) -> str:
    numbers = [v * column.scale for v in map(_number, values) if v is not None]
    if not numbers:
        texts = sorted({str(v) for v in values if v is not None})
        return ", ".join(texts) or "-"
    mean = statistics.fmean(numbers)
    return f"{mean:.4g} ± {statistics.stdev(numbers):.2g}" if len(numbers) > 1 else f"{mean:.4g}"


def _error(error: str | None) -> str:
    return f": {' '.join(error.split())}" if error else ""


def markdown(spec: Spec, rows: list[dict]) -> str:
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault((row["dataset"], row["config"], row["overrides"]), []).append(row)
    with_overrides = any(key[2] for key in groups)
    columns = [c for c in spec.table if any(row.get(c.metric) is not None for row in rows)]
    header = ["dataset", "config", *(["overrides"] if with_overrides else []), "runs ok",
              *(c.label for c in columns)]
    lines = [f"# {spec.path.name}", "",
             "Mean ± sample standard deviation over the repeats that finished; every run is a row of results.csv.",
             "", "| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for (dataset, config, overrides), members in groups.items():
        ok = [row for row in members if row["status"] == "ok"]
        cells = [dataset, config, *([overrides or "-"] if with_overrides else []), f"{len(ok)} / {len(members)}",
                 *(_cell([row.get(c.metric) for row in ok], c) for c in columns)]
        lines.append("| " + " | ".join(cells) + " |")
    failed = [row for row in rows if row["status"] not in ("ok", "not run")]
    if failed:
        lines += ["", "Not finished:", ""]
        lines += [f"- {row['run']}: {row['status']}{_error(row['error'])}" for row in failed]
    return "\n".join(lines) + "\n"

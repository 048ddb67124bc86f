"""``hil-gcs export``: a run of the catalogue to MATLAB .mat and a tidy CSV
(ground_station/export.py reads and writes the time series)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ground_station.export import (
    ExportError,
    default_export_path,
    load_timeseries,
    write_mat,
    write_tidy_csv,
)


def export(args: argparse.Namespace) -> int:
    """``hil-gcs export RUN --mat|--csv [--out FILE]``."""
    from ground_station.catalogue import CatalogueError, resolve_entries
    from hil.cli_args import fail, output_file_problem

    if not (args.mat or args.csv):
        print("error: say what to write: --mat, --csv or both", file=sys.stderr)
        return 2
    if args.out and (problem := output_file_problem(args.out, "--out")):
        return fail("hil-gcs export", problem)
    try:
        entries = resolve_entries(args.run, catalogue=args.catalogue)
    except CatalogueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if len(entries) > 1:
        names = ", ".join(e.controller for e in entries)
        print(f"error: run {entries[0].run.id} flew {names}: export one, e.g. "
              f"{entries[0].run.id}:{entries[0].controller}", file=sys.stderr)
        return 2
    entry = entries[0]
    try:
        ts = load_timeseries(entry.run.folder, entry.controller or None)
        ts.info.update(run_id=entry.run.id, kind=entry.run.kind,
                       scenario=entry.run.scenario or "", created=entry.run.created)
        written = []
        for wanted, suffix, writer in ((args.mat, ".mat", write_mat),
                                       (args.csv, ".csv", write_tidy_csv)):
            if not wanted:
                continue
            if args.out:
                out = Path(args.out)
                if args.mat and args.csv:
                    out = out.with_suffix(suffix)
            else:
                out = default_export_path(ts, suffix)
            written.append(writer(ts, out))
    except ExportError as err:
        print(f"error: {err}", file=sys.stderr)
        return 3
    print(f"exported {len(ts.signals)} signals x {ts.t.size} samples of {entry.label} "
          f"({ts.source.name}) to {', '.join(map(str, written))}", file=sys.stderr)
    return 0


def add_cli(subparsers) -> argparse.ArgumentParser:
    """Register ``export`` on a command's subparsers; return its parser."""
    from ground_station.catalogue import add_catalogue_argument

    p = subparsers.add_parser(
        "export",
        help="a run's time series as MATLAB .mat and/or a tidy CSV",
        description="Write the time series of a run (hil-sim timeseries_<controller>.csv or "
        "a HIL flight.tlog) for analysis elsewhere. --mat: one variable per signal, the time "
        "vector t (s), 'units' and 'info' structs (scipy.io.savemat, MATLAB v5). --csv: a "
        "tidy table time,signal,value,unit. Default output beside the source in the run "
        "folder (timeseries_h2hinf.mat, flight_tidy.csv, ...). RUN is a run id, a unique "
        "prefix, 'latest' or a run folder; RUN:CONTROLLER picks one controller of a hil-sim "
        "run.",
    )
    p.add_argument("run", metavar="RUN", help="run id[:controller] or run folder")
    p.add_argument("--mat", action="store_true", help="write a MATLAB .mat file")
    p.add_argument("--csv", action="store_true", help="write a tidy CSV table")
    p.add_argument("--out", metavar="FILE",
                   help="output file (with both --mat and --csv: its suffix is replaced)")
    add_catalogue_argument(p)
    p.set_defaults(func=export)
    return p

"""The run catalogue: every run and every design, recorded in SQLite (the paper's Figure 7).

A run is a folder (``runs/<something>/``) whose files stay where they are; the catalogue holds
what ran (kind, command line, controller), with which parameter, scenario and gains files (path
and SHA-256 of the content, so a later edit of a file shows), when (UTC, ISO 8601), and its
figures (the ``summary.json`` dict, as JSON). A few figures are also columns, indexed, for
queries: the peak attitude deviation, the settling time and a pass flag, both for the whole run
(worst over its controllers) and per controller (table ``run_controllers``).

The database is the standard library's :mod:`sqlite3` in WAL mode with a busy timeout, and
every write is one ``BEGIN IMMEDIATE`` transaction, so any number of processes may record at
once (a campaign's workers, a test session) without corrupting it or failing. Its schema version
is SQLite's ``user_version``. A file that is not a catalogue is reported, never overwritten.

Where the catalogue is: ``--catalogue PATH``, else ``$SAUCER_CATALOGUE``, else the user's data
folder, ``$XDG_DATA_HOME/saucer-hil/catalogue.sqlite`` (``~/.local/share/saucer-hil/`` when
``XDG_DATA_HOME`` is not set), as the XDG base directory specification says: one catalogue
per user, whatever the working directory, so ``hil-gcs runs list`` anywhere shows every run. The
run folders themselves stay where the commands wrote them (``runs/<timestamp>/`` of the working
directory by default); the catalogue holds their absolute paths.

Figures of a run (``figures``), as the commands write them to ``summary.json``:

- ``hil-sim``: ``{"scenario": ..., "controllers": {"h2hinf": {...}, "pid": {...}}}``, one
  entry per controller, each the dict of :func:`controller.metrics.attitude_summary`;
- ``hil-gcs report`` (a HIL or demo flight): ``{"attitude": {...}, "max_altitude_m": ...}``;
- anything else (a design's gains document, a campaign): used as it is.

The key figures of one controller: ``peak_attitude_dev_deg`` = the largest of
``peak_{roll,pitch,yaw}_dev_deg``; ``settling_time_s``; ``pass`` = the figures' own ``pass``
if they have one, else settled (``settling_time_s`` not None) and not ``diverged``; None when
the figures have no attitude response (a design).

Examples
--------
>>> run_id = record_run("hil-sim", "runs/sim-1", figures=summary)     # doctest: +SKIP
>>> print(compare_runs([run_id, "20261213-2315"]).text())              # doctest: +SKIP
"""

from __future__ import annotations

import argparse
import datetime as dt
import hashlib
import json
import math
import os
import secrets
import shlex
import sqlite3
import sys
import time
import urllib.parse
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from hil.cli_args import positive_int

SCHEMA_VERSION = 1
CATALOGUE_ENV = "SAUCER_CATALOGUE"
DATA_FOLDER = "saucer-hil"  # under $XDG_DATA_HOME
CATALOGUE_NAME = "catalogue.sqlite"
DEFAULT_CATALOGUE_TEXT = f"$XDG_DATA_HOME/{DATA_FOLDER}/{CATALOGUE_NAME}"
BUSY_TIMEOUT_S = 60.0
KINDS = ("hil-sim", "hil-demo", "hil", "campaign", "hil-design")
LATEST = "latest"
OFF = "off"

_SCHEMA_V1 = (
    """CREATE TABLE runs (
        seq INTEGER PRIMARY KEY AUTOINCREMENT,
        id TEXT NOT NULL UNIQUE,
        kind TEXT NOT NULL,
        created TEXT NOT NULL,
        command TEXT,
        folder TEXT NOT NULL,
        scenario TEXT,
        controller TEXT,
        params_file TEXT,
        params_sha256 TEXT,
        scenario_file TEXT,
        scenario_sha256 TEXT,
        gains_file TEXT,
        gains_sha256 TEXT,
        figures TEXT NOT NULL DEFAULT '{}',
        peak_attitude_dev_deg REAL,
        settling_time_s REAL,
        pass INTEGER
    )""",
    "CREATE INDEX runs_created ON runs (created)",
    "CREATE INDEX runs_kind ON runs (kind)",
    "CREATE INDEX runs_scenario ON runs (scenario)",
    "CREATE INDEX runs_peak ON runs (peak_attitude_dev_deg)",
    "CREATE INDEX runs_settling ON runs (settling_time_s)",
    "CREATE INDEX runs_pass ON runs (pass)",
    """CREATE TABLE run_controllers (
        run_seq INTEGER NOT NULL REFERENCES runs (seq) ON DELETE CASCADE,
        controller TEXT NOT NULL,
        peak_attitude_dev_deg REAL,
        settling_time_s REAL,
        pass INTEGER,
        PRIMARY KEY (run_seq, controller)
    )""",
    "CREATE INDEX run_controllers_controller ON run_controllers (controller)",
    "CREATE INDEX run_controllers_peak ON run_controllers (peak_attitude_dev_deg)",
    "CREATE INDEX run_controllers_settling ON run_controllers (settling_time_s)",
    "CREATE INDEX run_controllers_pass ON run_controllers (pass)",
)
# _MIGRATIONS[n]: the statements that take a version-n catalogue to version n + 1.
_MIGRATIONS: dict[int, tuple[str, ...]] = {}
_OUR_TABLES = {"runs", "run_controllers", "sqlite_sequence"}


class CatalogueError(RuntimeError):
    """The catalogue cannot be used (missing, not a catalogue, corrupt, locked) or a run
    reference does not resolve; the message names the file or the reference."""


# ---------------------------------------------------------------------------------------------
# Records


@dataclass
class Run:
    """One catalogued run (a row of ``runs``); ``figures`` is the stored dict."""

    id: str
    kind: str
    created: str
    folder: str
    command: str | None = None
    scenario: str | None = None
    controller: str | None = None
    params_file: str | None = None
    params_sha256: str | None = None
    scenario_file: str | None = None
    scenario_sha256: str | None = None
    gains_file: str | None = None
    gains_sha256: str | None = None
    figures: dict = field(default_factory=dict)
    peak_attitude_dev_deg: float | None = None
    settling_time_s: float | None = None
    passed: bool | None = None

    def controllers(self) -> list[str]:
        """The controllers this run flew (the keys of ``figures["controllers"]`` if there are
        any, else those named in ``controller``, comma-separated); ``[""]`` if none."""
        per = self.figures.get("controllers")
        if isinstance(per, dict) and per:
            return list(per)
        names = [c.strip() for c in (self.controller or "").split(",") if c.strip()]
        return names or [""]


@dataclass
class Entry:
    """One controller of one run: what ``list`` prints a line for and ``compare`` a column."""

    run: Run
    controller: str

    @property
    def label(self) -> str:
        """``ID`` or ``ID:CONTROLLER`` (the reference that selects this entry)."""
        many = len(self.run.controllers()) > 1
        return f"{self.run.id}:{self.controller}" if many and self.controller else self.run.id

    def figures(self) -> dict:
        """This controller's figures, flattened to scalars (see :func:`entry_figures`)."""
        return entry_figures(self.run.figures, self.controller)


def user_data_folder() -> Path:
    """``$XDG_DATA_HOME/saucer-hil``, or ``~/.local/share/saucer-hil`` when ``XDG_DATA_HOME`` is
    unset or not absolute (the XDG base directory specification)."""
    base = os.environ.get("XDG_DATA_HOME", "")
    root = Path(base) if base and Path(base).is_absolute() else Path.home() / ".local" / "share"
    return root / DATA_FOLDER


def catalogue_path(catalogue: str | os.PathLike | None = None) -> Path:
    """The catalogue file: ``catalogue`` if given, else ``$SAUCER_CATALOGUE``, else
    ``catalogue.sqlite`` in :func:`user_data_folder`."""
    if catalogue:
        return Path(catalogue).expanduser()
    env = os.environ.get(CATALOGUE_ENV)
    return Path(env).expanduser() if env else user_data_folder() / CATALOGUE_NAME


def file_sha256(path: str | os.PathLike) -> str:
    """SHA-256 (hex) of a file's content."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _file_ref(path: str | os.PathLike | None) -> tuple[str | None, str | None]:
    """(absolute path, SHA-256) of a file; for a file that cannot be read, the path as given
    (``<perturbed>`` of a parameter set made in memory, say) and None."""
    if path is None or str(path) == "":
        return None, None
    p = Path(path).expanduser().absolute()
    try:
        return str(p), file_sha256(p)
    except OSError:
        return str(path), None


def _jsonable(value: object) -> object:
    """JSON-ready copy: numpy scalars and arrays to Python, non-finite floats to None."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if hasattr(value, "tolist") and not isinstance(value, str | bytes):
        return _jsonable(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, bool | int | float | str) or value is None:
        return value
    return str(value)


def _flatten(d: dict, prefix: str = "") -> dict:
    out: dict = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        elif isinstance(v, bool | int | float | str) or v is None:
            out[key] = v
    return out


def entry_figures(figures: dict, controller: str = "") -> dict:
    """Scalar figures of one controller of a run, flattened (``a.b`` for nested dicts; lists
    are left out).

    ``hil-sim`` figures give ``figures["controllers"][controller]``; ``hil-gcs report``
    figures give their ``attitude`` entries and their other scalars (without ``source``);
    other figures are flattened as they are.
    """
    per = figures.get("controllers")
    if isinstance(per, dict) and per:
        chosen = per.get(controller) if controller else next(iter(per.values()))
        return _flatten(chosen) if isinstance(chosen, dict) else {}
    if isinstance(figures.get("attitude"), dict):
        out = _flatten(figures["attitude"])
        rest = {k: v for k, v in figures.items() if k not in ("attitude", "source", "plots")}
        for k, v in _flatten(rest).items():
            out.setdefault(k, v)
        return out
    return _flatten(figures)


def _finite(x: object) -> float | None:
    if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
        return None
    return float(x)


def key_figures(flat: dict) -> tuple[float | None, float | None, bool | None]:
    """(peak attitude deviation in deg, settling time in s, pass) of flattened figures."""
    peaks = [_finite(flat.get(f"peak_{ax}_dev_deg")) for ax in ("roll", "pitch", "yaw")]
    peaks = [p for p in peaks if p is not None]
    peak = max(peaks) if peaks else None
    settling = _finite(flat.get("settling_time_s"))
    if isinstance(flat.get("pass"), bool):
        return peak, settling, flat["pass"]
    if peak is None:
        return None, settling, None
    return peak, settling, settling is not None and not flat.get("diverged", False)


def _aggregate(keys: list[tuple[float | None, float | None, bool | None]]):
    """The worst over controllers: largest peak, largest settling time (None if any controller
    never settled), pass only if all pass."""
    scored = [k for k in keys if k[0] is not None or k[2] is not None]
    if not scored:
        return None, None, None
    peaks = [k[0] for k in scored if k[0] is not None]
    settle = [k[1] for k in scored]
    passes = [k[2] for k in scored if k[2] is not None]
    return (
        max(peaks) if peaks else None,
        None if any(s is None for s in settle) else max(settle),
        all(passes) if passes else None,
    )


# ---------------------------------------------------------------------------------------------
# The database


def _connect(path: Path, *, create: bool) -> sqlite3.Connection:
    """Open (and, if ``create``, make) the catalogue; check and migrate its schema."""
    if path.is_dir():
        raise CatalogueError(f"catalogue {path} is a folder, not a file")
    if not path.exists():
        if not create:
            raise CatalogueError(
                f"no catalogue at {path} (no run recorded there yet; choose another with "
                f"--catalogue PATH or ${CATALOGUE_ENV})"
            )
        path.parent.mkdir(parents=True, exist_ok=True)
    uri = "file:" + urllib.parse.quote(str(path.absolute())) + ("?mode=rwc" if create else
                                                                 "?mode=rw")
    try:
        con = sqlite3.connect(uri, uri=True, timeout=BUSY_TIMEOUT_S, isolation_level=None)
    except sqlite3.Error as exc:
        raise CatalogueError(f"cannot open catalogue {path}: {exc}") from exc
    try:
        con.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
        _prepare(con, path)
    except sqlite3.OperationalError as exc:
        con.close()
        if "locked" in str(exc) or "busy" in str(exc):
            raise CatalogueError(f"catalogue {path} stayed locked by another process for "
                                 f"{BUSY_TIMEOUT_S:g} s ({exc})") from exc
        raise CatalogueError(f"cannot use catalogue {path}: {exc}") from exc
    except sqlite3.DatabaseError as exc:
        con.close()
        raise CatalogueError(
            f"{path} is not a usable run catalogue ({exc}); the file was left as it is - "
            f"move it away or choose another with --catalogue PATH"
        ) from exc
    except BaseException:
        con.close()
        raise
    return con


def _retry_locked(fn, *, deadline_s: float = BUSY_TIMEOUT_S):
    """Call ``fn`` again while SQLite reports the database locked (PRAGMA journal_mode does
    not always wait on the busy handler)."""
    end = time.monotonic() + deadline_s
    while True:
        try:
            return fn()
        except sqlite3.OperationalError as exc:
            if "locked" not in str(exc) and "busy" not in str(exc):
                raise
            if time.monotonic() > end:
                raise
            time.sleep(0.01 + secrets.randbelow(20) / 1000)


def _prepare(con: sqlite3.Connection, path: Path) -> None:
    # Reading the header first: a file that is not SQLite fails here, before any write.
    version = con.execute("PRAGMA user_version").fetchone()[0]
    if version > SCHEMA_VERSION:
        raise CatalogueError(
            f"catalogue {path} has schema version {version}; this program knows up to "
            f"{SCHEMA_VERSION} (a newer saucer-hil wrote it)"
        )
    if version == 0:
        tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        if tables - _OUR_TABLES:
            raise CatalogueError(
                f"{path} is an SQLite database but not a run catalogue (tables: "
                f"{', '.join(sorted(tables))}); the file was left as it is"
            )
    mode = con.execute("PRAGMA journal_mode").fetchone()[0]
    if mode.lower() != "wal":
        _retry_locked(lambda: con.execute("PRAGMA journal_mode = WAL").fetchone())
    con.execute("PRAGMA synchronous = NORMAL")
    con.execute("PRAGMA foreign_keys = ON")
    if version == SCHEMA_VERSION:
        return
    with _write(con):
        version = con.execute("PRAGMA user_version").fetchone()[0]  # another process may
        if version == 0:  # have made it meanwhile
            for stmt in _SCHEMA_V1:
                con.execute(stmt)
            version = 1
        while version < SCHEMA_VERSION:
            for stmt in _MIGRATIONS[version]:
                con.execute(stmt)
            version += 1
        con.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")


class _write:
    """``with _write(con):`` one ``BEGIN IMMEDIATE`` ... ``COMMIT`` (rolled back on error)."""

    def __init__(self, con: sqlite3.Connection) -> None:
        self.con = con

    def __enter__(self) -> sqlite3.Connection:
        self.con.execute("BEGIN IMMEDIATE")
        return self.con

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.con.execute("COMMIT")
        else:
            self.con.execute("ROLLBACK")


def _guard(path: Path):
    """Turn SQLite errors during a query into a :class:`CatalogueError` naming the file."""

    class _G:
        def __enter__(self):
            return self

        def __exit__(self, exc_type, exc, tb):
            if exc_type is not None and issubclass(exc_type, sqlite3.Error):
                raise CatalogueError(f"catalogue {path}: {exc}") from exc
            return False

    return _G()


def _new_id(now: dt.datetime) -> str:
    return now.strftime("%Y%m%d-%H%M%S-") + secrets.token_hex(2)


def _command_text(command: str | Sequence[str] | None) -> str:
    if command is None:
        command = [Path(sys.argv[0]).name, *sys.argv[1:]] if sys.argv else []
    if isinstance(command, str):
        return command
    return shlex.join(str(c) for c in command)


def record_run(
    kind: str,
    folder: str | os.PathLike,
    *,
    params_file: str | os.PathLike | None = None,
    scenario_file: str | os.PathLike | None = None,
    gains_file: str | os.PathLike | None = None,
    controller: str | None = None,
    figures: dict | None = None,
    command: str | Sequence[str] | None = None,
    catalogue: str | os.PathLike | None = None,
    scenario: str | None = None,
) -> str:
    """Record a run (or a design) in the catalogue and return its id.

    Parameters
    ----------
    kind : str
        One of :data:`KINDS`: ``hil-sim``, ``hil-demo``, ``hil`` (a HIL session),
        ``campaign``, ``hil-design``.
    folder : path
        The run folder (for a design, the folder of the gains file); stored absolute. Its
        files are not copied.
    params_file, scenario_file, gains_file : path, optional
        Stored absolute, with the SHA-256 of their content (None if unreadable).
    controller : str, optional
        The controller(s) flown, comma-separated (``h2hinf``, ``pid``, ``h2hinf,pid``);
        default the keys of ``figures["controllers"]``.
    figures : dict, optional
        The run's figures (its ``summary.json`` dict); default ``FOLDER/summary.json`` if
        there is one, else ``{}``. Non-finite numbers are stored as null.
    command : str or list of str, optional
        The command line; default this process's ``sys.argv``.
    catalogue : path, optional
        The catalogue file (see :func:`catalogue_path`); made with its folder if missing.
    scenario : str, optional
        The scenario's name; default ``figures["scenario"]``, else the scenario file's stem.

    Returns
    -------
    str
        The run id, ``YYYYMMDD-HHMMSS-xxxx`` (UTC time and 4 random hex digits).

    Raises
    ------
    ValueError
        On an unknown ``kind``.
    CatalogueError
        If the catalogue file is not a catalogue, is corrupt, or cannot be written.
    """
    if kind not in KINDS:
        raise ValueError(f"unknown run kind {kind!r}; one of {', '.join(KINDS)}")
    folder_p = Path(folder).expanduser().absolute()
    if figures is None:
        summary = folder_p / "summary.json"
        try:
            figures = json.loads(summary.read_text()) if summary.is_file() else {}
        except (OSError, ValueError):
            figures = {}
    figures = _jsonable(dict(figures))
    refs = {name: _file_ref(p) for name, p in
            (("params", params_file), ("scenario", scenario_file), ("gains", gains_file))}
    if scenario is None:
        scenario = figures.get("scenario") if isinstance(figures.get("scenario"), str) else None
        if scenario is None and refs["scenario"][0]:
            scenario = Path(refs["scenario"][0]).stem
    draft = Run(id="", kind=kind, created="", folder=str(folder_p), controller=controller,
                figures=figures)
    if controller is None and isinstance(figures.get("controllers"), dict):
        controller = ",".join(figures["controllers"]) or None
        draft.controller = controller
    per = [(c, key_figures(entry_figures(figures, c))) for c in draft.controllers()]
    peak, settling, passed = _aggregate([k for _, k in per])
    path = catalogue_path(catalogue)
    con = _connect(path, create=True)
    try:
        with _guard(path):
            for _ in range(100):
                now = dt.datetime.now(dt.UTC)
                run_id = _new_id(now)
                try:
                    with _write(con):
                        cur = con.execute(
                            "INSERT INTO runs (id, kind, created, command, folder, scenario, "
                            "controller, params_file, params_sha256, scenario_file, "
                            "scenario_sha256, gains_file, gains_sha256, figures, "
                            "peak_attitude_dev_deg, settling_time_s, pass) "
                            "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                            (run_id, kind, now.isoformat(timespec="milliseconds"),
                             _command_text(command), str(folder_p), scenario, controller,
                             *refs["params"], *refs["scenario"], *refs["gains"],
                             json.dumps(figures, allow_nan=False), peak, settling,
                             None if passed is None else int(passed)),
                        )
                        con.executemany(
                            "INSERT INTO run_controllers (run_seq, controller, "
                            "peak_attitude_dev_deg, settling_time_s, pass) VALUES (?,?,?,?,?)",
                            [(cur.lastrowid, c, k[0], k[1], None if k[2] is None else int(k[2]))
                             for c, k in per],
                        )
                    return run_id
                except sqlite3.IntegrityError as exc:
                    if "runs.id" not in str(exc):
                        raise
            raise CatalogueError(f"catalogue {path}: could not draw a free run id")
    finally:
        con.close()


DESIGN_FIGURES = ("bounds", "true_norms", "gain_norm", "n_vertices", "solver",
                  "vertex_max_real_pole", "full_loop_vertex_max_real_pole")


def design_figures(doc: dict) -> dict:
    """The figures of a design, from its gains document (``hil-design``): the bounds, true
    norms, gain norm, vertex count, solver and worst poles (the gains themselves stay in the
    gains file, which the catalogue hashes)."""
    figures = {k: doc[k] for k in DESIGN_FIGURES if k in doc}
    for key in ("vertex_max_real_pole", "full_loop_vertex_max_real_pole"):
        values = figures.get(key)
        if isinstance(values, list) and values:
            figures[f"worst_{key}"] = max(values)
        elif isinstance(values, int | float):
            figures[f"worst_{key}"] = values
    return figures


def try_record_run(kind: str, folder: str | os.PathLike, **kwargs) -> str | None:
    """:func:`record_run`, for the end of a command: print ``catalogued as ID in PATH`` (or a
    warning, if the catalogue is unusable) to stderr, never raise; return the id or None.

    A catalogue of ``off`` (``--catalogue off``, ``SAUCER_CATALOGUE=off``) records nothing."""
    if str(kwargs.get("catalogue") or os.environ.get(CATALOGUE_ENV) or "") == OFF:
        return None
    try:
        run_id = record_run(kind, folder, **kwargs)
    except (CatalogueError, ValueError, OSError) as exc:
        print(f"warning: run not catalogued: {exc}", file=sys.stderr)
        return None
    print(f"catalogued as {run_id} in {catalogue_path(kwargs.get('catalogue'))}",
          file=sys.stderr)
    return run_id


_COLUMNS = ("id, kind, created, folder, command, scenario, controller, params_file, "
            "params_sha256, scenario_file, scenario_sha256, gains_file, gains_sha256, figures, "
            "peak_attitude_dev_deg, settling_time_s, pass")


def _row_to_run(row: tuple) -> Run:
    *head, figures, peak, settling, passed = row
    try:
        figs = json.loads(figures) if figures else {}
    except ValueError:
        figs = {}
    return Run(*head, figures=figs, peak_attitude_dev_deg=peak, settling_time_s=settling,
               passed=None if passed is None else bool(passed))


def list_runs(
    *,
    kind: str | None = None,
    scenario: str | None = None,
    controller: str | None = None,
    limit: int | None = None,
    catalogue: str | os.PathLike | None = None,
) -> list[Run]:
    """Catalogued runs, newest first, optionally only of a ``kind``, a ``scenario`` (name)
    or that flew a ``controller``; at most ``limit``.

    Raises
    ------
    CatalogueError
        If there is no catalogue at the path, or it is not a catalogue.
    """
    path = catalogue_path(catalogue)
    where, args = [], []
    if kind:
        where.append("kind = ?")
        args.append(kind)
    if scenario:
        where.append("scenario = ?")
        args.append(scenario)
    if controller:
        where.append("seq IN (SELECT run_seq FROM run_controllers WHERE controller = ?)")
        args.append(controller)
    sql = f"SELECT {_COLUMNS} FROM runs"
    if where:
        sql += " WHERE " + " AND ".join(where)
    sql += " ORDER BY created DESC, seq DESC"
    if limit is not None:
        sql += " LIMIT ?"
        args.append(int(limit))
    con = _connect(path, create=False)
    try:
        with _guard(path):
            return [_row_to_run(r) for r in con.execute(sql, args)]
    finally:
        con.close()


def get_run(ref: str, *, catalogue: str | os.PathLike | None = None) -> Run:
    """The run whose id is ``ref`` or starts with it (``latest``: the newest run).

    Raises
    ------
    CatalogueError
        If no run, or more than one, matches (the message lists them), or the catalogue is
        unusable.
    """
    path = catalogue_path(catalogue)
    con = _connect(path, create=False)
    try:
        with _guard(path):
            if ref == LATEST:
                rows = con.execute(
                    f"SELECT {_COLUMNS} FROM runs ORDER BY created DESC, seq DESC LIMIT 1"
                ).fetchall()
            else:
                rows = con.execute(f"SELECT {_COLUMNS} FROM runs WHERE id = ?", (ref,)).fetchall()
                if not rows:
                    rows = con.execute(
                        f"SELECT {_COLUMNS} FROM runs WHERE substr(id, 1, ?) = ? "
                        "ORDER BY created DESC LIMIT 11", (len(ref), ref)
                    ).fetchall()
    finally:
        con.close()
    if not rows:
        raise CatalogueError(f"no run {ref!r} in catalogue {path}")
    if len(rows) > 1:
        ids = ", ".join(r[0] for r in rows[:10]) + (", ..." if len(rows) > 10 else "")
        raise CatalogueError(f"run {ref!r} is ambiguous in {path}: {ids}")
    return _row_to_run(rows[0])


def count_runs(*, catalogue: str | os.PathLike | None = None) -> int:
    """Number of runs in the catalogue."""
    path = catalogue_path(catalogue)
    con = _connect(path, create=False)
    try:
        with _guard(path):
            return int(con.execute("SELECT count(*) FROM runs").fetchone()[0])
    finally:
        con.close()


def check_catalogue(*, catalogue: str | os.PathLike | None = None) -> list[str]:
    """SQLite's ``integrity_check`` and ``foreign_key_check`` of the catalogue: ``["ok"]`` if
    sound, else the problems found."""
    path = catalogue_path(catalogue)
    con = _connect(path, create=False)
    try:
        with _guard(path):
            result = [r[0] for r in con.execute("PRAGMA integrity_check")]
            orphans = con.execute("PRAGMA foreign_key_check").fetchall()
    finally:
        con.close()
    if orphans:
        result = [r for r in result if r != "ok"] + [f"foreign key: {o}" for o in orphans]
    return result


def _folder_run(folder: Path) -> Run:
    """A run folder not in the catalogue, read as a run (its ``summary.json`` as figures)."""
    try:
        figures = json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError):
        figures = {}
    sims = sorted(folder.glob("timeseries_*.csv"))
    kind = "hil-sim" if sims else "hil"
    controller = ",".join(p.stem.removeprefix("timeseries_") for p in sims) or None
    if isinstance(figures.get("controllers"), dict):
        controller = ",".join(figures["controllers"]) or controller
    mtime = dt.datetime.fromtimestamp(folder.stat().st_mtime, dt.UTC)
    return Run(id=folder.name, kind=kind, created=mtime.isoformat(timespec="seconds"),
               folder=str(folder.absolute()), controller=controller,
               scenario=figures.get("scenario") if isinstance(figures.get("scenario"), str)
               else None, figures=figures)


def resolve_entries(ref: str, *, catalogue: str | os.PathLike | None = None) -> list[Entry]:
    """The entries a reference names: ``ID`` (or a prefix, or ``latest``) gives every
    controller of the run, ``ID:CONTROLLER`` one; a path to a run folder is read directly
    (its ``summary.json``), catalogued or not.

    Raises
    ------
    CatalogueError
        If the run or the controller does not exist.
    """
    p = Path(ref)
    if p.is_dir():
        run, wanted = _folder_run(p), None
    else:
        head, sep, tail = ref.rpartition(":")
        if sep and head and not Path(ref).exists():
            ref, wanted = head, tail
        else:
            wanted = None
        if Path(ref).is_dir():
            run = _folder_run(Path(ref))
        else:
            run = get_run(ref, catalogue=catalogue)
    names = run.controllers()
    if wanted is not None:
        if wanted not in names:
            raise CatalogueError(
                f"run {run.id} has no controller {wanted!r} (it has: "
                f"{', '.join(n or '-' for n in names)})"
            )
        names = [wanted]
    return [Entry(run, n) for n in names]


# ---------------------------------------------------------------------------------------------
# Tables


def _fmt(value: object) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def _short_time(iso: str) -> str:
    return iso[:19].replace("T", " ")


def text_table(header: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    """Rows as aligned text columns (floats to 4 significant digits, None as ``-``)."""
    cells = [[_fmt(c) for c in r] for r in rows]
    widths = [max([len(h), *(len(r[i]) for r in cells)]) for i, h in enumerate(header)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True)).rstrip(),
             "  ".join("-" * w for w in widths)]
    for r in cells:
        lines.append("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
    return "\n".join(lines)


@dataclass
class CompareTable:
    """Figures of several runs side by side: ``rows`` of ``(name, [value per column])``."""

    columns: list[str]
    rows: list[tuple[str, list[object]]]
    entries: list[Entry] = field(default_factory=list, repr=False)

    def text(self) -> str:
        """The table as aligned text, one column per run entry."""
        return text_table(["figure", *self.columns], [[n, *v] for n, v in self.rows])

    def value(self, name: str, column: int | str) -> object:
        """One cell, by figure name and column index or label."""
        j = column if isinstance(column, int) else self.columns.index(column)
        for n, v in self.rows:
            if n == name:
                return v[j]
        raise KeyError(name)

    def __str__(self) -> str:
        return self.text()


_META_ROWS = (("kind", lambda e: e.run.kind),
              ("created", lambda e: _short_time(e.run.created)),
              ("scenario", lambda e: e.run.scenario),
              ("controller", lambda e: e.controller or None),
              ("params sha256", lambda e: (e.run.params_sha256 or "")[:12] or None),
              ("scenario sha256", lambda e: (e.run.scenario_sha256 or "")[:12] or None),
              ("gains sha256", lambda e: (e.run.gains_sha256 or "")[:12] or None))


def compare_runs(refs: Sequence[str], *,
                 catalogue: str | os.PathLike | None = None) -> CompareTable:
    """Figures of runs side by side (see :func:`resolve_entries` for the references; a run
    with two controllers gives two columns).

    Rows: kind, time, scenario, controller, the short hashes of the files, the key figures
    (``peak_attitude_dev_deg``, ``settling_time_s``, ``pass``), then every scalar figure any of
    the entries has, in order of first appearance (``-`` where an entry lacks it).
    """
    entries = [e for ref in refs for e in resolve_entries(ref, catalogue=catalogue)]
    flats = [e.figures() for e in entries]
    rows: list[tuple[str, list[object]]] = [(n, [f(e) for e in entries]) for n, f in _META_ROWS]
    keys = [key_figures(f) for f in flats]
    rows += [("peak_attitude_dev_deg", [k[0] for k in keys]),
             ("settling_time_s", [k[1] for k in keys]),
             ("pass", [k[2] for k in keys])]
    names: list[str] = []
    shown = {n for n, _ in _META_ROWS} | {"settling_time_s", "pass"}
    for f in flats:
        names += [n for n in f if n not in names and n not in shown]
    rows += [(n, [f.get(n) for f in flats]) for n in names]
    return CompareTable(columns=[e.label for e in entries], rows=rows, entries=entries)


def list_table(runs: Sequence[Run]) -> str:
    """The ``runs list`` table: a line per controller of each run, newest first."""
    rows = []
    for run in runs:
        for c in run.controllers():
            e = Entry(run, c)
            peak, settle, ok = key_figures(e.figures())
            rows.append([e.label, run.kind, _short_time(run.created), run.scenario, c or None,
                         peak, settle, ok])
    return text_table(["id", "kind", "created (UTC)", "scenario", "controller", "peak dev deg",
                       "settling s", "pass"], rows)


def show_text(run: Run) -> str:
    """Every field of a run and its figures (as indented JSON)."""
    fields = [("id", run.id), ("kind", run.kind), ("created", run.created),
              ("folder", run.folder), ("command", run.command), ("scenario", run.scenario),
              ("controller", run.controller),
              ("params file", run.params_file), ("params sha256", run.params_sha256),
              ("scenario file", run.scenario_file), ("scenario sha256", run.scenario_sha256),
              ("gains file", run.gains_file), ("gains sha256", run.gains_sha256),
              ("peak attitude dev", _fmt(run.peak_attitude_dev_deg) + " deg"),
              ("settling time", _fmt(run.settling_time_s) + " s"),
              ("pass", _fmt(run.passed))]
    width = max(len(k) for k, _ in fields)
    lines = [f"{k.ljust(width)} : {_fmt(v)}" for k, v in fields]
    lines.append("figures:")
    lines.append(json.dumps(run.figures, indent=2))
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# Command line: hil-gcs runs list|show|compare


def add_catalogue_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--catalogue PATH`` (for any command that records or reads runs)."""
    parser.add_argument(
        "--catalogue",
        metavar="PATH",
        help=f"run catalogue (default ${CATALOGUE_ENV}, else {DEFAULT_CATALOGUE_TEXT}; "
        "'off': record nothing)",
    )


def runs_list(args: argparse.Namespace) -> int:
    """``hil-gcs runs list``: the catalogued runs, newest first."""
    try:
        runs = list_runs(kind=args.kind, scenario=args.scenario, controller=args.controller,
                         limit=args.limit, catalogue=args.catalogue)
    except CatalogueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if not runs:
        print(f"no runs in {catalogue_path(args.catalogue)}", file=sys.stderr)
        return 0
    print(list_table(runs))
    return 0


def runs_show(args: argparse.Namespace) -> int:
    """``hil-gcs runs show RUN``: all fields and figures of a run."""
    try:
        run = resolve_entries(args.run, catalogue=args.catalogue)[0].run
    except CatalogueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(run.__dict__, indent=2))
    else:
        print(show_text(run))
    return 0


def plot_compare(entries: Sequence[Entry], out: str | os.PathLike) -> list[str]:
    """Roll, pitch and yaw of the entries' time series overlaid (three panels) in ``out``
    (PNG); return the labels of the entries that had no time series (left out).

    Raises
    ------
    CatalogueError
        If none of the entries has a time series.
    """
    from ground_station.export import ExportError, load_timeseries

    series, missing = [], []
    for e in entries:
        try:
            series.append((e, load_timeseries(e.run.folder, e.controller or None)))
        except ExportError:
            missing.append(e.label)
    if not series:
        raise CatalogueError("none of the runs has a time series to plot")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for ax, name in zip(axes, ("roll", "pitch", "yaw"), strict=True):
        for e, ts in series:
            if f"{name}_deg" in ts.signals:
                extra = f", {e.controller}" if e.controller and ":" not in e.label else ""
                label = f"{e.label} ({e.run.kind}{extra})"
                ax.plot(ts.t, ts.signals[f"{name}_deg"], lw=1.1, label=label)
        ax.set_ylabel(f"{name} (deg)")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=7)
    scen = sorted({e.run.scenario for e, _ in series if e.run.scenario})
    axes[0].set_title("attitude" + (f": {', '.join(scen)}" if scen else ""))
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return missing


def runs_compare(args: argparse.Namespace) -> int:
    """``hil-gcs runs compare RUN RUN...``: figures side by side, ``--plot`` the attitudes."""
    try:
        table = compare_runs(args.runs, catalogue=args.catalogue)
    except CatalogueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(table.text())
    if args.plot:
        try:
            missing = plot_compare(table.entries, args.plot)
        except CatalogueError as err:
            print(f"error: {err}", file=sys.stderr)
            return 3
        for label in missing:
            print(f"warning: {label}: no time series in its folder, not plotted",
                  file=sys.stderr)
        print(f"wrote {args.plot}", file=sys.stderr)
    return 0


def add_cli(subparsers) -> argparse.ArgumentParser:
    """Register ``runs`` (``list``, ``show``, ``compare``) on a command's subparsers (the
    object ``ArgumentParser.add_subparsers`` returns); return its parser."""
    runs = subparsers.add_parser(
        "runs",
        help="the run catalogue: list, show and compare runs",
        description="The runs and designs recorded in the catalogue (SQLite; --catalogue PATH, "
        f"${CATALOGUE_ENV}, or {DEFAULT_CATALOGUE_TEXT}, ~/.local/share/{DATA_FOLDER}/ without "
        "XDG_DATA_HOME). RUN is a run id, a unique prefix of "
        "one, 'latest', or a run folder; RUN:CONTROLLER picks one controller of a run that "
        "flew several (hil-sim flies h2hinf and pid).",
    )
    sub = runs.add_subparsers(dest="runs_command", required=True)

    ls = sub.add_parser("list", help="catalogued runs, newest first")
    ls.add_argument("--kind", choices=KINDS, help="only runs of this kind")
    ls.add_argument("--scenario", help="only runs of this scenario (name)")
    ls.add_argument("--controller", help="only runs that flew this controller")
    ls.add_argument("--limit", type=positive_int, default=50, help="at most this many runs (50)")
    add_catalogue_argument(ls)
    ls.set_defaults(func=runs_list)

    sh = sub.add_parser("show", help="all fields and figures of a run")
    sh.add_argument("run", metavar="RUN", help="run id, unique prefix, 'latest', or folder")
    sh.add_argument("--json", action="store_true", help="print the record as JSON")
    add_catalogue_argument(sh)
    sh.set_defaults(func=runs_show)

    cp = sub.add_parser(
        "compare",
        help="figures of runs side by side; --plot overlays their attitudes",
        description="Print the figures of the runs side by side, one column per run (per "
        "controller of a run that flew several); with --plot, overlay their roll, pitch and "
        "yaw from the time series in the run folders (timeseries_<controller>.csv of "
        "hil-sim, flight.tlog of a HIL flight).",
    )
    cp.add_argument("runs", nargs="+", metavar="RUN", help="run id[:controller] or folder")
    cp.add_argument("--plot", metavar="OUT.png", help="write the overlaid attitude plot")
    add_catalogue_argument(cp)
    cp.set_defaults(func=runs_compare)
    return runs

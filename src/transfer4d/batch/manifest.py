"""A batch manifest: the captures to run, each with its target and its own settings.

TOML::

    [track]                     # shared by every row (as in `t4d run --config`)
    frames = 60

    [[row]]
    name = "bear"               # the row's folder OUT/<name>/ (default: the capture's file or folder name)
    capture = "captures/bear"   # relative paths are relative to the manifest
    target = "meshes/cow.obj"   # or "gt"
    track = { sigma = 0.05 }    # this row's settings, over the shared ones

CSV: a header with ``capture``, ``target``, optionally ``name``, and one column per setting named
``stage.setting`` (``track.sigma``), each cell a TOML value (``0.05``, ``true``, ``[12, 30]``) or a path; an empty
cell leaves the setting to the shared block (``--config``).

Path settings (``track.background``, ``track.intrinsics``) are relative to the manifest too; those of ``--config``
are taken as given. Settings are checked when the manifest is read (a typo fails the batch at once, naming the
row); whether a capture exists is checked when its row runs, on the worker, which may see other paths than the
machine that submits.
"""

from __future__ import annotations

import csv
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from transfer4d.errors import InputError
from transfer4d.pipeline import STAGE_ORDER, STAGES, RunConfig, resolve_settings

ROW_KEYS = ("name", "capture", "target", *STAGE_ORDER)
#: Settings that are paths: relative ones are relative to the manifest, like capture and target.
PATH_SETTINGS = {("track", "background"), ("track", "intrinsics")}
_SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


@dataclass(frozen=True)
class BatchRow:
    """One capture of a batch: run as ``t4d run CAPTURE --target TARGET -o OUT/<name>`` with ``stages``."""

    name: str
    capture: str
    target: str
    stages: dict[str, dict] = field(default_factory=dict)

    def config(self, out_root: Path) -> RunConfig:
        return RunConfig(capture=Path(self.capture), target=self.target, out=Path(out_root) / self.name,
                         stages={k: dict(v) for k, v in self.stages.items()})  # fmt: skip


def _resolve_path(value: str, base: Path) -> str:
    if value == "gt":
        return value
    path = Path(value).expanduser()
    return str(path if path.is_absolute() else base / path)


def _merge(shared: dict[str, dict], own: dict[str, dict]) -> dict[str, dict]:
    return {stage: {**shared.get(stage, {}), **own.get(stage, {})} for stage in STAGE_ORDER}


def _with_paths_resolved(stages: dict[str, dict], base: Path) -> dict[str, dict]:
    return {
        stage: {k: _resolve_path(v, base) if (stage, k) in PATH_SETTINGS and isinstance(v, str) else v
                for k, v in table.items()}
        for stage, table in stages.items()
    }  # fmt: skip


def _check_row(row: BatchRow, where: str) -> None:
    if not _SAFE_NAME.match(row.name):
        raise InputError(f"{where}: name {row.name!r} must be letters, digits, '.', '_' or '-' (it names a folder)")
    for stage in STAGE_ORDER:
        try:
            resolve_settings(STAGES[stage], row.stages.get(stage, {}))
        except InputError as exc:
            raise InputError(f"{where} [{stage}]: {exc}") from None


def _shared_tables(data: dict, path: Path) -> dict[str, dict]:
    shared = {}
    for stage in STAGE_ORDER:
        table = data.get(stage, {})
        if not isinstance(table, dict):
            raise InputError(f"{path}: [{stage}] must be a table of settings, got {table!r}")
        shared[stage] = table
    return shared


def _toml_rows(path: Path, data: dict) -> list[tuple[str, dict]]:
    unknown = sorted(set(data) - {"row", *STAGE_ORDER})
    if unknown:
        raise InputError(f"{path}: unknown section(s) {', '.join(unknown)} (a manifest has [[row]] entries and "
                         f"[track]/[skeleton]/[transfer] tables)")  # fmt: skip
    rows = data.get("row", [])
    if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        raise InputError(f"{path}: `row` must be an array of tables ([[row]] entries)")
    return [(f"{path} row {i + 1}", r) for i, r in enumerate(rows)]


def _csv_rows(path: Path, text: str) -> list[tuple[str, dict]]:
    reader = csv.DictReader(text.splitlines())
    columns = reader.fieldnames or []
    for column in columns:
        stage = column.split(".", 1)[0]
        if column not in ("name", "capture", "target") and (stage not in STAGE_ORDER or "." not in column):
            raise InputError(f"{path}: column {column!r} is neither name/capture/target nor stage.setting "
                             f"({', '.join(STAGE_ORDER)})")  # fmt: skip
    rows = []
    for line, record in enumerate(reader, start=2):
        if None in record:
            raise InputError(f"{path} line {line}: more cells than columns")
        row: dict = {}
        for column, cell in record.items():
            if cell is None or cell.strip() == "":
                continue
            if "." in column:
                stage, key = column.split(".", 1)
                row.setdefault(stage, {})[key] = _cell_value(cell.strip())
            else:
                row[column] = cell.strip()
        rows.append((f"{path} line {line}", row))
    return rows


def _cell_value(cell: str):
    """A CSV cell read as a TOML value (0.05, true, [12, 30], "text"), else as the text itself (a path)."""
    try:
        return tomllib.loads(f"value = {cell}")["value"]
    except tomllib.TOMLDecodeError:
        return cell


def read_manifest(path: str | Path, *, shared: dict[str, dict] | None = None) -> list[BatchRow]:
    """The rows of a ``.toml`` or ``.csv`` manifest (``shared``: settings under the manifest's own shared tables,
    e.g. from ``--config``). Every problem is an ``InputError`` naming the file and the row."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: manifest not found") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a UTF-8 text file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read the manifest ({exc.strerror})") from None
    base = path.resolve().parent
    shared = {stage: dict((shared or {}).get(stage, {})) for stage in STAGE_ORDER}
    if path.suffix.lower() == ".toml":
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise InputError(f"{path}: invalid TOML ({exc})") from None
        shared = _merge(shared, _with_paths_resolved(_shared_tables(data, path), base))
        entries = _toml_rows(path, data)
    elif path.suffix.lower() == ".csv":
        entries = _csv_rows(path, text)
    else:
        raise InputError(f"{path}: a manifest is a .toml or .csv file")
    rows = [_row(where, entry, base, shared) for where, entry in entries]
    if not rows:
        raise InputError(f"{path}: the manifest has no rows")
    names = [r.name for r in rows]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise InputError(f"{path}: row names must be unique (each is a folder); repeated: {', '.join(duplicates)}")
    return rows


def _row(where: str, entry: dict, base: Path, shared: dict[str, dict]) -> BatchRow:
    unknown = sorted(set(entry) - set(ROW_KEYS))
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(unknown)} (a row has {', '.join(ROW_KEYS)})")
    for key in ("capture", "target"):
        if not isinstance(entry.get(key), str) or not entry[key].strip():
            raise InputError(f"{where}: `{key}` must be given as a path" + (" or 'gt'" if key == "target" else ""))
    own = {}
    for stage in STAGE_ORDER:
        table = entry.get(stage, {})
        if not isinstance(table, dict):
            raise InputError(f"{where}: `{stage}` must be a table of settings, got {table!r}")
        own[stage] = table
    own = _with_paths_resolved(own, base)
    capture = _resolve_path(entry["capture"], base)
    name = entry.get("name") or Path(entry["capture"].rstrip("/")).stem
    if not isinstance(name, str):
        raise InputError(f"{where}: `name` must be a string, got {name!r}")
    row = BatchRow(name=name, capture=capture, target=_resolve_path(entry["target"], base), stages=_merge(shared, own))
    _check_row(row, where)
    return row

"""Result tables kept in a markdown file (the README), rewritten from the committed result files so that the
numbers a reader sees cannot drift from the cells behind them.

A table lives between two markers; the opening one names the table and the result folders it is read from:

    <!-- results-table ablations: results/cpu-ablations beside results/cpu-main -->
    ...  (rewritten by `gaudp-workbench results DIR --readme README.md`)
    <!-- /results-table -->

Folders are relative to the markdown file. The tables (TABLES):
- "ablations" (two folders): the paper's ablation table with local GauDP and LargeDP, one row per task: the
  first folder's cells, the second's GauDP (and DP, for w/o Gaussian, which is DP parameter for parameter); a
  cell not yet evaluated reads "queued", with the paper's number beside it.
- "reliance" (one folder): every input reliance run under the folder, as RESULTS.md tables them.

A number quoted in prose that moves when other cells are added (a Holm-adjusted p moves with every row of the
paired table) lives between inline markers naming the folder, the task and the method of its paired-table row:

    Holm p = <!-- results-value holm: results | PlaceFood-rf | DP -->1.4e-6<!-- /results-value -->

The values (VALUES): "holm" (the row's Holm-adjusted p), "p" (its exact McNemar p), written with two
significant digits as the prose writes them (0.057, 1.4e-6, 1).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from gaudp.errors import BadInputError
from gaudp.evaluate.result_files import find_reliance_runs, find_results
from gaudp.evaluate.tables import (
    ABLATION_ONLY_ROWS,
    STANDS_IN,
    TASK_ORDER,
    PairedRow,
    best_result,
    clean_results,
    paired_rows,
)
from gaudp.sim import TASKS

_OPEN = re.compile(r"<!-- results-table (?P<name>[\w-]+): (?P<first>\S+)(?: beside (?P<second>\S+))? -->\n")
_CLOSE = "<!-- /results-table -->"
_VALUE_START = "<!-- results-value "
_VALUE = re.compile(
    r"<!-- results-value (?P<name>[\w-]+): (?P<folder>[^|<>\n]+?) \| (?P<task>[^|<>\n]+?) \| "
    r"(?P<method>[^|<>\n]+?) -->(?P<old>[^<\n]*)<!-- /results-value -->"
)
_VALUE_FORM = "<!-- results-value NAME: FOLDER | TASK | METHOD -->VALUE<!-- /results-value -->"


def _pct(x: float) -> str:
    """A Wilson end in percent as the README writes it: one decimal, 0 and 100 bare."""
    v = 100 * x
    return "0" if v == 0 else "100" if v == 100 else f"{v:.1f}"


def _counted(r: dict) -> str:
    return f"{r['successes']}/{r['episodes']}"


def ablation_table(ablation: list[dict], main: list[dict]) -> list[str]:
    """The README's ablation table: a row per task, a column per row of the ablation and model-size tables that
    the main table lacks (LargeDP among them), then GauDP (the main plan's cell)."""
    header = [
        "task",
        *[f"{m} (= {STANDS_IN[m]})" if m in STANDS_IN else m for m in ABLATION_ONLY_ROWS],
        "GauDP",
    ]
    lines = ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    for task in TASK_ORDER:
        paper = TASKS[task].paper_success
        cells = []
        for m in ABLATION_ONLY_ROWS:
            r = best_result(ablation, m, task, robust=False)
            if r is not None:
                lo, hi = r["wilson95"]
                cells.append(f"**{_counted(r)}** [{_pct(lo)}, {_pct(hi)}] (paper {paper[m]} %)")
                continue
            stand_in = best_result(main, STANDS_IN[m], task, robust=False) if m in STANDS_IN else None
            if stand_in is not None:
                cells.append(f"{_counted(stand_in)}, {STANDS_IN[m]}'s (paper {paper[m]} %)")
            else:
                cells.append(f"queued (paper {paper[m]} %)")
        g = best_result(main, "GauDP", task, robust=False)
        cells.append(f"{'-' if g is None else _counted(g)} (paper {paper['GauDP']} %)")
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    return lines


def _ablations(cells: Path, main: Path) -> list[str]:
    # the main protocol's unperturbed cells of each folder
    return ablation_table(clean_results(find_results(cells)), clean_results(find_results(main)))


def _reliance(folder: Path) -> list[str]:
    from gaudp.evaluate.reliance import reliance_table_markdown

    return reliance_table_markdown(find_reliance_runs(folder))


# table name -> (the function that renders it from its marker's folders, how many folders it reads)
TABLES = {"ablations": (_ablations, 2), "reliance": (_reliance, 1)}


def _p_text(p: float) -> str:
    """A p-value as prose writes it: two significant digits, the exponent without its leading zero."""
    return f"{p:.2g}".replace("e-0", "e-")


# value name -> what it reads off a row of the paired table (gaudp.evaluate.tables.paired_rows)
VALUES = {"holm": lambda row: _p_text(row.holm), "p": lambda row: _p_text(row.pair.p_value)}


def _folder(path: Path, marker: str, name: str) -> Path:
    folder = path.parent / name
    if not folder.is_dir():
        raise BadInputError(f"{path}: {marker} names {name}, not a folder", field="readme")
    return folder


def _sync_tables(path: Path, text: str) -> tuple[str, list[str]]:
    out, pos, names = [], 0, []
    for m in _OPEN.finditer(text):
        if m.start() < pos:
            continue
        end = text.find(_CLOSE, m.end())
        if end < 0:
            raise BadInputError(
                f"{path}: results-table {m['name']!r} has no closing {_CLOSE}", field="readme"
            )
        if m["name"] not in TABLES:
            raise BadInputError(
                f"{path}: unknown results-table {m['name']!r}; known: {', '.join(TABLES)}", field="readme"
            )
        render, wanted = TABLES[m["name"]]
        named = [m[key] for key in ("first", "second") if m[key]]
        if len(named) != wanted:
            raise BadInputError(
                f"{path}: results-table {m['name']!r} reads {wanted} folder(s) ('A' or 'A beside B'), "
                f"got {len(named)}",
                field="readme",
            )
        folders = [_folder(path, f"results-table {m['name']!r}", name) for name in named]
        out += [text[pos : m.end()], "\n".join(render(*folders)) + "\n"]
        pos, names = end, [*names, m["name"]]
    out.append(text[pos:])
    return "".join(out), names


# a folder (resolved) -> its paired table by (task, method); kept across pages that quote the same folder
PairedTables = dict[Path, dict[tuple[str, str], PairedRow]]


def _sync_values(path: Path, text: str, rows: PairedTables) -> tuple[str, list[str]]:
    found = list(_VALUE.finditer(text))
    starts = {m.start() for m in re.finditer(re.escape(_VALUE_START), text)}
    broken = sorted(starts - {m.start() for m in found})
    if broken:
        line = text.count("\n", 0, broken[0]) + 1
        raise BadInputError(f"{path}:{line}: a results-value marker is not {_VALUE_FORM}", field="readme")
    out, pos, names = [], 0, []
    for m in found:
        if m["name"] not in VALUES:
            raise BadInputError(
                f"{path}: unknown results-value {m['name']!r}; known: {', '.join(VALUES)}", field="readme"
            )
        folder = _folder(path, f"results-value {m['name']!r}", m["folder"]).resolve()
        if folder not in rows:
            table = paired_rows(clean_results(find_results(folder)))
            rows[folder] = {(r.task, r.method): r for r in table}
        row = rows[folder].get((m["task"], m["method"]))
        if row is None:
            known = sorted(method for task, method in rows[folder] if task == m["task"])
            raise BadInputError(
                f"{path}: results-value {m['name']!r}: no paired row {m['task']} | {m['method']} under "
                f"{m['folder']}; that task's rows: {', '.join(known) or 'none'}",
                field="readme",
            )
        value_start = m.start("old")
        out += [text[pos:value_start], VALUES[m["name"]](row)]
        pos = m.end("old")
        names.append(m["name"])
    out.append(text[pos:])
    counted = [f"{n} ({names.count(n)})" for n in dict.fromkeys(names)]
    return "".join(out), counted


def synced_text(path: str | os.PathLike, paired: PairedTables | None = None) -> str:
    """The markdown file `path` with every marked table and value rewritten from its folders' result files
    (the file itself untouched); a broken marker is an error naming the file. `paired`: see sync_readme."""
    path = Path(path)
    text, _ = _sync_tables(path, path.read_text())
    text, _ = _sync_values(path, text, {} if paired is None else paired)
    return text


def sync_readme(path: str | os.PathLike, paired: PairedTables | None = None) -> list[str]:
    """Rewrite every marked table and value in the markdown file `path` from its folders' result files
    (atomically; the file is left as it was when any marker is broken). Returns the names of the tables
    rewritten, then each value name with its count ('holm (7)'). `paired`: one dict passed to every page
    of a run, so pages quoting the same folder read its paired table once."""
    from gaudp.io import atomic_write_text

    path = Path(path)
    text, tables = _sync_tables(path, path.read_text())
    text, values = _sync_values(path, text, {} if paired is None else paired)
    if tables or values:
        atomic_write_text(path, text)
    return [*tables, *values]

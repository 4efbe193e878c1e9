"""The README's marked result tables and quoted values are the committed result files' own: rewriting them
changes nothing, and a rewrite reads its folders, fills what is evaluated and leaves a broken file as it was."""

from __future__ import annotations

import json

import pytest

from gaudp.errors import BadInputError
from gaudp.evaluate.readme_tables import TABLES, sync_readme, synced_text
from tests.helpers.paths import ROOT


def _block(text: str, name: str) -> str:
    start = text.index(f"<!-- results-table {name}:")
    return text[text.index("\n", start) + 1 : text.index("<!-- /results-table -->", start)]


def test_the_readmes_ablation_table_is_the_committed_cells():
    """Merging a cell's results without rewriting the README (`results results --readme README.md`) fails
    here, so the README's ablation table cannot fall behind the cells."""
    text = (ROOT / "README.md").read_text()
    render, _ = TABLES["ablations"]  # what sync_readme writes there
    table = render(ROOT / "results" / "cpu-ablations", ROOT / "results" / "cpu-main")
    assert _block(text, "ablations") == "\n".join(table) + "\n"


def test_the_readmes_reliance_table_has_every_committed_run():
    """Every committed reliance run (a plan's reliance.json, a `reliance --out` file) is a row of the README's
    table: a cell's reliance job that commits without the README rewritten fails here."""
    text = _block((ROOT / "README.md").read_text(), "reliance")
    runs = list((ROOT / "results").rglob("reliance*.json"))
    rows = [line for line in text.splitlines() if line.startswith("| ") and line.split(" | ")[0] != "| task"]
    assert len(runs) >= 30 and len(rows) == len(runs)
    wprefuse = next(r for r in rows if r.startswith("| PlaceFood-rf | w/o prefuse | cpu-ablations |"))
    assert "| 0.0092 (1.3×) |" in wprefuse  # its Gaussian grids, as reliance.json records them


def test_the_pages_quoted_values_are_the_committed_cells():
    """A Holm p quoted in prose moves with every row the paired table gains: merging a cell without
    `results results --readme README.md --readme docs/ablations.md` fails here."""
    paired = {}  # both pages quote results/: its paired table, read once
    for page in (ROOT / "README.md", ROOT / "docs" / "ablations.md"):
        text = page.read_text()
        assert text.count("<!-- results-value holm:") >= 4, page
        assert synced_text(page, paired) == text, f"{page} quotes a value its cells no longer give"
    assert list(paired) == [(ROOT / "results").resolve()]


def _cell(root, task, kind, ablation, k, n, lo, hi):
    d = root / task / f"{kind}-{ablation}"
    d.mkdir(parents=True)
    r = {"task": task, "policy_kind": kind, "ablation": ablation, "episodes": n, "successes": k}
    (d / "results.json").write_text(json.dumps(r | {"success_rate": k / n, "wilson95": [lo, hi]}))


def test_sync_fills_the_marked_table_and_leaves_a_broken_file_alone(tmp_path):
    _cell(tmp_path / "abl", "PlaceFood-rf", "gaudp", "no_prefuse", 48, 50, 0.865, 0.989)
    _cell(tmp_path / "main", "PlaceFood-rf", "dp", "none", 92, 100, 0.85, 0.959)
    _cell(tmp_path / "main", "PlaceFood-rf", "gaudp", "none", 61, 100, 0.512, 0.7)
    readme = tmp_path / "README.md"
    readme.write_text(
        "intro\n<!-- results-table ablations: abl beside main -->\nold\n<!-- /results-table -->\nend\n"
    )
    assert sync_readme(readme) == ["ablations"]
    text = readme.read_text()
    assert text.startswith(
        "intro\n<!-- results-table ablations: abl beside main -->\n| task | w/ unify coor. |"
    )
    assert text.endswith("<!-- /results-table -->\nend\n") and "old" not in text
    row = next(line for line in text.splitlines() if line.startswith("| PlaceFood-rf |"))
    cells = row.strip("| ").split(" | ")
    assert cells[1] == "queued (paper 1 %)"  # w/ unify coor.: not evaluated
    assert cells[2] == "**48/50** [86.5, 98.9] (paper 4 %)"  # w/o prefuse
    assert cells[4] == "92/100, DP's (paper 12 %)"  # w/o Gaussian: DP's cell
    assert cells[7] == "61/100 (paper 15 %)"  # GauDP, from the second folder
    lift = next(line for line in text.splitlines() if line.startswith("| LiftBarrier-rf |"))
    assert lift.endswith("| queued (paper 60 %) | - (paper 72 %) |")
    for broken, match in (
        ("<!-- results-table ablations: abl beside main -->\nno end\n", "no closing"),
        (
            "<!-- results-table tables: abl beside main -->\n<!-- /results-table -->\n",
            "unknown results-table",
        ),
        (
            "<!-- results-table ablations: abl beside gone -->\n<!-- /results-table -->\n",
            "gone, not a folder",
        ),
        (
            "<!-- results-table ablations: abl -->\n<!-- /results-table -->\n",
            "reads 2 folder",
        ),
        (
            "<!-- results-table reliance: abl beside main -->\n<!-- /results-table -->\n",
            "reads 1 folder",
        ),
    ):
        readme.write_text(broken)
        with pytest.raises(BadInputError, match=match):
            sync_readme(readme)
        assert readme.read_text() == broken
    readme.write_text("no markers\n")
    assert sync_readme(readme) == [] and readme.read_text() == "no markers\n"


def test_results_rewrites_the_readme_it_is_given_and_names_a_missing_one(tmp_path):
    from typer.testing import CliRunner

    from workbench.cli import app

    _cell(tmp_path / "abl", "LiftBarrier-rf", "dp", "large", 30, 50, 0.46, 0.73)
    (tmp_path / "main").mkdir()
    readme = tmp_path / "README.md"
    readme.write_text("<!-- results-table ablations: abl beside main -->\n<!-- /results-table -->\n")
    res = CliRunner().invoke(app, ["results", str(tmp_path / "abl"), "--readme", str(readme)])
    assert res.exit_code == 0, res.output
    assert f"{readme}: rewrote ablations" in res.output
    assert "| **30/50** [46.0, 73.0] (paper 60 %) | - (paper 72 %) |" in readme.read_text()
    res = CliRunner().invoke(app, ["results", str(tmp_path / "abl"), "--readme", str(tmp_path / "nope.md")])
    assert res.exit_code != 0 and "--readme" in res.output and "nope.md: not a file" in res.output


def _logged_cell(root, kind, ablation, outcomes):
    d = root / "LiftBarrier-rf" / f"{kind}-{ablation}"
    d.mkdir(parents=True)
    lines = [json.dumps({"seed": 1000 + i, "success": ok}) for i, ok in enumerate(outcomes)]
    (d / "episodes.jsonl").write_text("\n".join(lines) + "\n")
    k, n = sum(outcomes), len(outcomes)
    r = {"task": "LiftBarrier-rf", "policy_kind": kind, "ablation": ablation, "episodes": n, "successes": k}
    r |= {"success_rate": k / n, "wilson95": [0.0, 1.0], "plan": {"name": "p", "protocol": ""}}
    (d / "results.json").write_text(json.dumps(r))


def _value(folder, task, method, name="holm", old="?"):
    return f"<!-- results-value {name}: {folder} | {task} | {method} -->{old}<!-- /results-value -->"


def test_sync_fills_quoted_values_from_the_paired_table_and_leaves_a_broken_file_alone(tmp_path):
    # 20 seeds: GauDP solves all; DP none (a 0 to 20 split, exact p = 2 / 2**20 = 1.9e-6); LargeDP all but
    # three (0 to 3, p = 2 / 8 = 0.25). Holm over the two rows: the smaller p doubled (3.8e-6), the larger
    # times one (0.25).
    _logged_cell(tmp_path / "res", "gaudp", "none", [True] * 20)
    _logged_cell(tmp_path / "res", "dp", "none", [False] * 20)
    _logged_cell(tmp_path / "res", "dp", "large", [True] * 17 + [False] * 3)
    page = tmp_path / "docs" / "page.md"
    page.parent.mkdir()
    page.write_text(
        f"DP: Holm {_value('../res', 'LiftBarrier-rf', 'DP')}, p {_value('../res', 'LiftBarrier-rf', 'DP', 'p')};\n"
        f"LargeDP: Holm {_value('../res', 'LiftBarrier-rf', 'LargeDP', old='0.9')}.\n"
    )
    assert sync_readme(page) == ["holm (2)", "p (1)"]
    assert page.read_text() == (
        f"DP: Holm {_value('../res', 'LiftBarrier-rf', 'DP', old='3.8e-6')}, "
        f"p {_value('../res', 'LiftBarrier-rf', 'DP', 'p', old='1.9e-6')};\n"
        f"LargeDP: Holm {_value('../res', 'LiftBarrier-rf', 'LargeDP', old='0.25')}.\n"
    )
    for broken, match in (
        (
            f"a\n{_value('../res', 'LiftBarrier-rf', 'DP')[:-24]} no close\n",
            r"page.md:2: a results-value marker",
        ),
        (_value("../res", "LiftBarrier-rf", "DP", "ratio"), "unknown results-value 'ratio'; known: holm, p"),
        (_value("../gone", "LiftBarrier-rf", "DP"), "names ../gone, not a folder"),
        (_value("../res", "LiftBarrier-rf", "DP3(XYZ)"), "that task's rows: DP, LargeDP"),
        (_value("../res", "PlaceFood-rf", "DP"), "that task's rows: none"),
    ):
        page.write_text(broken)
        with pytest.raises(BadInputError, match=match):
            sync_readme(page)
        assert page.read_text() == broken

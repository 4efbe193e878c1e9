"""The one rule for which cell a cell is read against seed by seed (gaudp.evaluate.pairs), the episodes a cell
counts, and the paired table and the web app's cell view agreeing on the committed results."""

from __future__ import annotations

import json
from pathlib import Path

from gaudp.evaluate.cells import find_cells, pairing
from gaudp.evaluate.episode_log import cell_episodes
from gaudp.evaluate.pairs import episode_limit, paired_reference
from gaudp.evaluate.result_files import find_results
from gaudp.evaluate.tables import best_result, build_tables, clean_results
from tests.helpers.paths import ROOT


def _cell(
    tmp_path: Path, name: str, kind: str, *, plan="a", episodes=10, max_steps=None, logged=True, **extra
):
    folder = tmp_path / name
    folder.mkdir()
    if logged:
        (folder / "episodes.jsonl").write_text(json.dumps({"seed": 1000, "success": True}) + "\n")
    result = {
        "task": "LiftBarrier-rf",
        "policy_kind": kind,
        "ablation": "none",
        "episodes": episodes,
        "max_steps": max_steps,
        "plan": {"name": plan, "protocol": ""},
        **extra,
    }
    return result, folder


def _reference(cell, candidates):
    found = paired_reference(cell[0], candidates, lambda c: c)
    return None if found is None else found[1].name


def test_the_reference_is_gaudp_for_every_method_and_dp_for_gaudp(tmp_path):
    dp, gaudp, dp3 = (_cell(tmp_path, k, k) for k in ("dp", "gaudp", "dp3"))
    cells = [dp, gaudp, dp3]
    assert (_reference(dp, cells), _reference(dp3, cells), _reference(gaudp, cells)) == (
        "gaudp",
        "gaudp",
        "dp",
    )
    assert _reference(gaudp, [gaudp, dp3]) is None  # no DP cell


def test_the_reference_shares_the_protocol_and_the_perturbations(tmp_path):
    dp = _cell(tmp_path, "dp", "dp")
    sampler = _cell(tmp_path, "g100", "gaudp", episodes=100)
    sampler[0]["plan"]["protocol"] = "ddpm100"
    lit = _cell(tmp_path, "glit", "gaudp", episodes=100, robustness=["lighting"])
    plain = _cell(tmp_path, "g", "gaudp", episodes=5)
    assert _reference(dp, [sampler, lit, plain]) == "g"  # fewer episodes, but the same experiment
    assert _reference(dp, [sampler, lit]) is None


def test_of_several_the_reference_is_logged_then_own_plan_then_same_limit_then_most_episodes_then_path(
    tmp_path,
):
    """Each candidate beats the ones after it on exactly one key of the order."""
    me = _cell(tmp_path, "me", "dp", plan="a", max_steps=440)
    unlogged = _cell(tmp_path, "unlogged", "gaudp", plan="a", max_steps=440, episodes=999, logged=False)
    own = _cell(tmp_path, "own", "gaudp", plan="a", max_steps=None, episodes=5)
    limit = _cell(tmp_path, "limit", "gaudp", plan="b", max_steps=440, episodes=5)
    most = _cell(tmp_path, "most_b", "gaudp", plan="b", max_steps=500, episodes=100)
    tie = _cell(tmp_path, "most_a", "gaudp", plan="b", max_steps=500, episodes=100)
    order = [unlogged, own, limit, most, tie]
    picked = []
    while order:
        picked.append(_reference(me, order))
        order = [c for c in order if c[1].name != picked[-1]]
    # unlogged loses to every logged cell; a tie of equals goes to the first folder in path order
    assert picked == ["own", "limit", "most_a", "most_b", "unlogged"]


def test_an_uncapped_cell_runs_under_its_tasks_limit():
    assert episode_limit({"task": "LiftBarrier-rf", "max_steps": None}) == 500
    assert episode_limit({"task": "LiftBarrier-rf", "max_steps": 500}) == 500
    assert episode_limit({"task": "LiftBarrier-rf", "max_steps": 440}) == 440


def test_a_cell_counts_only_the_episodes_of_its_seed_range(tmp_path):
    """A folder evaluated again with fewer episodes keeps the older lines; the cell's summary counts seeds
    seed_start..seed_end, and so do its episode list and its pairing."""
    folder = tmp_path / "LiftBarrier-rf" / "dp"
    folder.mkdir(parents=True)
    rows = [
        {"seed": s, "success": s % 2 == 0, "steps": 10, "first_success_step": 5} for s in range(1000, 1010)
    ]
    (folder / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in reversed(rows)))
    result = {"seed_start": 1000, "seed_end": 1003}
    assert [r["seed"] for r in cell_episodes(folder, result)] == [1000, 1001, 1002, 1003]
    assert len(cell_episodes(folder, {})) == 10  # a hand-run result without a range: every line
    summary = {
        "task": "LiftBarrier-rf",
        "policy_kind": "dp",
        "ablation": "none",
        "episodes": 4,
        "successes": 2,
        "success_rate": 0.5,
        "wilson95": [0.1, 0.9],
        "seed_start": 1000,
        "seed_end": 1003,
    }
    (folder / "results.json").write_text(json.dumps(summary))
    (cell,) = find_cells(tmp_path)
    assert sorted(e.seed for e in cell.logged) == [1000, 1001, 1002, 1003]


def test_the_paired_table_and_the_cell_view_name_the_same_reference_for_every_committed_cell():
    """On every committed cell of the main protocols: the row RESULTS.md prints for the table's cell and the
    web app's pairing of that cell agree on the reference's plan and on the split."""
    results = clean_results(find_results(ROOT / "results"))
    lines = build_tables(results).split("### Paired with GauDP on the same seeds")[1].split("\n### ")[0]
    cols = [
        [c.strip() for c in line.split("|")[1:-1]] for line in lines.splitlines() if line.startswith("| ")
    ]
    rows = {(c[0], c[1]): c[2:] for c in cols if c[0].endswith("-rf")}
    assert len(rows) >= 37  # every committed cell beside its GauDP
    cells = [c for c in find_cells(ROOT / "results") if not c.protocol and not c.result.get("robustness")]

    checked = 0
    for (task, method), (plan, seeds, a, b, only_a, only_b, *_) in rows.items():
        shown = best_result(results, method, task, robust=False)
        (cell,) = [c for c in cells if c.folder == Path(shown["path"]).resolve()]
        p = pairing(cell, cells)
        assert (p.other.plan, p.outcomes.seeds, p.outcomes.a, p.outcomes.b) == (
            plan,
            int(seeds),
            int(a),
            int(b),
        )
        assert (p.outcomes.only_a, p.outcomes.only_b) == (int(only_a), int(only_b))
        checked += 1
    assert checked == len(rows)


def test_a_hand_run_cell_names_no_plan_and_is_of_its_folders(tmp_path):
    """results.json of a hand-run evaluation names no plan; its folder (results/<plan>/<task>/<method>) does,
    so a DP cell still prefers the GauDP of its own folder to another folder's larger one."""

    def cell(plan, kind, episodes):
        folder = tmp_path / plan / "LiftBarrier-rf" / kind
        folder.mkdir(parents=True)
        (folder / "episodes.jsonl").write_text(json.dumps({"seed": 1000, "success": True}) + "\n")
        return {
            "task": "LiftBarrier-rf",
            "policy_kind": kind,
            "ablation": "none",
            "episodes": episodes,
        }, folder

    dp, own, other = cell("p1", "dp", 10), cell("p1", "gaudp", 10), cell("p2", "gaudp", 100)
    found = paired_reference(dp[0], [own, other], lambda c: c, dp[1])
    assert found is own
    assert paired_reference(dp[0], [own, other], lambda c: c) is other  # without its folder: most episodes

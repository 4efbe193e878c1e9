"""The paper's tables: numbers gathered from the task specs in the task list's order, one table per protocol."""

from gaudp.evaluate.tables import PAPER_ABLATION, PAPER_MAIN, TASK_ORDER, build_tables, method_name
from gaudp.sim import TASKS
from gaudp.variants import VARIANTS


def test_paper_rows_read_from_the_specs_in_task_order():
    assert TASK_ORDER == tuple(TASKS)  # the task list's own order (pinned to the paper's in tests/sim)
    # the paper's main table and ablation table, as printed
    assert PAPER_MAIN["GauDP"] == (72, 15, 2, 26, 0, 3)
    assert PAPER_MAIN["DP3(XYZ+RGB)"] == (31, 25, 1, 18, 0, 11)
    assert PAPER_ABLATION["w/ unify coor."] == (30, 1, 8, 26, 0, 0)
    assert sum(PAPER_MAIN["DP"]) / 6 == 5.0 and round(sum(PAPER_MAIN["GauDP"]) / 6, 2) == 19.67
    assert all(TASKS[t].label for t in TASK_ORDER)


def test_every_variant_has_a_row_name():
    names = {method_name({"policy_kind": v.kind, "ablation": v.ablation}) for v in VARIANTS}
    assert len(names) == len(VARIANTS) and "gaudp/none" not in names


def _result(kind, ablation, successes, episodes, protocol=""):
    return {
        "task": "LiftBarrier-rf",
        "policy_kind": kind,
        "ablation": ablation,
        "episodes": episodes,
        "successes": successes,
        "success_rate": successes / episodes,
        "wilson95": [0.0, 1.0],
        "inference_steps": 100 if protocol else 10,
        "plan": {"protocol": protocol},
    }


def test_protocols_get_their_own_tables():
    md = build_tables(
        [
            _result("gaudp", "none", 97, 100),
            _result("gaudp", "none", 12, 50, "ddpm100"),
            _result("gaudp", "unify_coords", 40, 100),
        ]
    )
    main, _, rest = md.partition("protocol ddpm100")
    assert "97% [0-100] n=100" in main and "n=50" not in main and "40% [0-100] n=100" in main
    assert "24% [0-100] n=50" in rest and "n=100" not in rest.split("### Efficiency")[0]


def test_bar_plot_draws_ours_beside_the_paper_with_intervals(tmp_path):
    """Ours beside the paper's bar for every method, including one the paper has no row for (the expert),
    and the paper's own bars alone when nothing was evaluated."""
    from gaudp.evaluate.tables import bar_plot

    ours = [_result("gaudp", "none", 97, 100), _result("expert", "none", 100, 100)]
    a = bar_plot(ours, tmp_path / "a.png").read_bytes()
    b = bar_plot([], tmp_path / "b.png").read_bytes()
    assert a[:8] == b[:8] == b"\x89PNG\r\n\x1a\n" and a != b

"""The paper's tables: numbers gathered from the task specs in the task list's order, one table per protocol."""

import json

import pytest

from gaudp.evaluate.tables import (
    PAPER_ABLATION,
    PAPER_LARGE_DP,
    PAPER_MAIN,
    TASK_ORDER,
    build_tables,
    method_name,
)
from gaudp.sim import TASKS
from gaudp.variants import VARIANTS


def test_paper_rows_read_from_the_specs_in_task_order():
    assert TASK_ORDER == tuple(TASKS)  # the task list's own order (pinned to the paper's in tests/sim)
    # the paper's main table and ablation table, as printed
    assert PAPER_MAIN["GauDP"] == (72, 15, 2, 26, 0, 3)
    assert PAPER_MAIN["DP3(XYZ+RGB)"] == (31, 25, 1, 18, 0, 11)
    assert PAPER_ABLATION["w/ unify coor."] == (30, 1, 8, 26, 0, 0)
    assert sum(PAPER_MAIN["DP"]) / 6 == 5.0 and round(sum(PAPER_MAIN["GauDP"]) / 6, 2) == 19.67
    # the model-size table (tab:large-dp): its DP and GauDP rows are the main table's
    assert PAPER_LARGE_DP["LargeDP"] == (60, 12, 4, 29, 0, 0) and sum(PAPER_LARGE_DP["LargeDP"]) / 6 == 17.5
    assert PAPER_LARGE_DP["DP"] == (9, 12, 6, 3, 0, 0) and PAPER_LARGE_DP["GauDP"] == (72, 15, 2, 26, 0, 3)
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
    # a probe's recipe ([train] set) is a protocol of its own, even with more episodes than the plain cell
    probe = _result("gaudp", "none", 0, 200)
    probe["plan"]["train_set"] = {"image_dropout": 0.3}
    md = build_tables([_result("gaudp", "none", 97, 100), probe])
    main, _, rest = md.partition("protocol image_dropout=0.3")
    assert "97% [0-100] n=100" in main and "n=200" not in main and "0% [0-100] n=200" in rest


def test_a_table_is_printed_where_one_of_its_own_rows_was_measured():
    """An ablation plan's cells print the ablation table, not a main table of dashes; GauDP's cell alone (the
    main table has its row) prints no ablation table; a LargeDP cell prints the model-size table beside the
    paper's 60 %. With nothing evaluated every table is printed, the paper's numbers alone."""

    def titles(md: str) -> list[str]:
        return [line.split(" [")[0] for line in md.splitlines() if line.startswith("### ")]

    ablation = build_tables([_result("gaudp", "unify_coords", 48, 50)])
    assert titles(ablation) == ["### Ablations (paper ablation table + global vs local appendix)"]
    assert "| 10.83% | 96.0% (1 task) |" in ablation
    gaudp = build_tables(
        [_result("gaudp", "none", 12, 50, "ddpm100"), _result("dp", "none", 9, 50, "ddpm100")]
    )
    assert titles(gaudp) == ["### Main comparison (paper Table: success rate across tasks)"]
    large = build_tables([_result("dp", "large", 40, 50)])
    row = next(line for line in large.splitlines() if line.startswith("| LargeDP |"))
    assert row.startswith("| LargeDP | 60% | 80% [0-100] n=50 | 12% | - |") and row.endswith(
        "| 17.50% | 80.0% (1 task) |"
    )
    assert titles(large) == ["### Model size (paper: DP scaled to GauDP-full's parameter count)"]
    timed = build_tables([_result("gaudp", "none", 45, 50) | {"train_hours": 0.8, "policy_calls_per_s": 2.5}])
    assert "| GauDP | 6.5 | 0.80 | 1.28 | 2.50 |" in timed and "### Robustness" not in timed
    everything = titles(build_tables([]))
    assert len(everything) == 5 and everything[-1].startswith("### Robustness")
    # perturbed cells alone: the success tables hold the paper's numbers, the robustness table the cells
    perturbed = {**_result("dp", "none", 1, 2, "perturbed"), "robustness": ["lighting"]}
    assert titles(build_tables([perturbed])) == [*everything[:3], everything[-1]]


def test_without_its_own_cells_w_o_gaussian_shows_dps_marked_as_dps():
    """The paper's "w/o Gaussian" is DP (gaudp/no_gaussian has DP's network, parameter for parameter): its
    ablation row shows DP's cell, named as DP's; a cell of its own replaces it."""

    def row(md: str, name: str) -> str:
        abl = md.split("### Ablations")[1]
        return next(line for line in abl.splitlines() if line.startswith(f"| {name} |"))

    unify = _result("gaudp", "unify_coords", 40, 50)  # an ablation cell, so the ablation table is printed
    dp_only = build_tables([_result("dp", "none", 84, 100), unify])
    assert "84% [0-100] n=100 (DP's)" in row(dp_only, "w/o Gaussian")
    assert "### Ablations" not in build_tables([_result("dp", "none", 84, 100)])  # a stand-in alone: no table
    own = build_tables([_result("dp", "none", 84, 100), _result("gaudp", "no_gaussian", 30, 50)])
    assert "60% [0-100] n=50 |" in row(own, "w/o Gaussian") and "DP's" not in row(own, "w/o Gaussian")
    assert "(DP's)" not in row(dp_only, "GauDP")


def test_bar_plot_draws_ours_beside_the_paper_with_intervals(tmp_path):
    """Ours beside the paper's bar for every method, including one the paper has no row for (the expert),
    and the paper's own bars alone when nothing was evaluated."""
    from gaudp.evaluate.plots import bar_plot, bar_series

    ours = [_result("gaudp", "none", 97, 100), _result("expert", "none", 100, 100)]
    ours.append(_result("dp", "none", 0, 100) | {"wilson95": [3.5e-18, 0.037]})  # an old file's rounding
    bars = {label: (rates, cis) for label, rates, cis, *_ in bar_series(ours)}
    assert list(bars) == [
        "DP (paper)",
        "DP (ours)",
        "GauDP (paper)",
        "GauDP (ours)",
        "Expert (scripted replay) (ours)",
    ]
    assert bars["GauDP (paper)"][0] == [72.0, 15.0, 2.0, 26.0, 0.0, 3.0]
    lb_rate, lb_ci = bars["DP (ours)"][0][0], bars["DP (ours)"][1][0]  # LiftBarrier-rf, in percent
    assert lb_rate == 0.0 and lb_ci == pytest.approx((0.0, 3.7)) and bars["DP (ours)"][0][1:] == [None] * 5
    assert [label for label, *_ in bar_series(ours, ["GauDP", "LargeDP"])] == [
        "GauDP (paper)",
        "GauDP (ours)",
    ]
    a = bar_plot(ours, tmp_path / "a.png").read_bytes()
    b = bar_plot([], tmp_path / "b.png").read_bytes()
    assert a[:8] == b[:8] == b"\x89PNG\r\n\x1a\n" and a != b


def test_a_policy_speed_run_renders_as_the_efficiency_table(tmp_path):
    """benchmarks/policy_speed.py --out writes a run; `results` finds it under DIR and prints each method's
    step time and call rate as ratios to DP of the same run, beside the paper's ratios."""
    import json

    from gaudp.evaluate.tables import write_tables

    def timed(params, step, ddpm100, ddpm10):
        return {"params": params, "train_step_s": step, "chunk_ddpm100_s": ddpm100, "chunk_ddpm10_s": ddpm10}

    run = {
        "benchmark": "policy_speed",
        "preset": "cpu",
        "device": "cpu",
        "threads": 1,
        "batch_size": 32,
        "recon": "checkpoints/recon_slim_cpu",
        "results": {
            "dp": timed(8_000_000, 0.5, 2.0, 0.25),
            "dp/large": timed(17_000_000, 1.0, 4.0, 0.5),
            "gaudp": {**timed(8_010_000, 0.6, 2.5, 0.4), "params_full": 17_000_000},
            "dense2d": {"params": 2_000_000, "train_step_s": 0.5, "chunk_dense_s": 0.05},
        },
    }
    (tmp_path / "efficiency").mkdir()
    (tmp_path / "efficiency" / "policy_speed_cpu.json").write_text(json.dumps(run))  # no "arms": 2
    four = {**run, "arms": 4, "results": {"dp": timed(14_000_000, 1.0, 3.0, 0.3)}}
    (tmp_path / "efficiency" / "policy_speed_cpu_4arms.json").write_text(json.dumps(four))
    written = write_tables(tmp_path)
    assert written["efficiency_plot"] == str(tmp_path / "efficiency.png")  # the ratios drawn, per arm count
    assert (tmp_path / "efficiency.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = written["text"]
    md, md4 = text.split("### Efficiency, measured in one run (2 arms)")[1].split("(4 arms)")
    dp4 = next(line for line in md4.splitlines() if line.startswith("| DP |"))
    assert dp4.endswith("| 1.000 (1.00x) | 0.33 (1.00x) | 3.33 (1.00x) | - | - |")  # the paper's: 2 arms only
    rows = {line.split(" | ")[0].strip("| "): line for line in md.splitlines() if line.startswith("| ")}
    assert "0.500 (1.00x) | 0.50 (1.00x) | 4.00 (1.00x) | 4.8 (1.00x) | 1.49 (1.00x)" in rows["DP"]
    assert "1.000 (2.00x) | 0.25 (0.50x) | 2.00 (0.50x) | - | -" in rows["LargeDP"]
    assert "8.010M (17.000M full) | 0.600 (1.20x) | 0.40 (0.80x) | 2.50 (0.62x)" in rows["GauDP"]
    assert "6.5 (1.35x) | 1.28 (0.86x)" in rows["GauDP"]
    assert "efficiency/policy_speed_cpu.json" in md and "DP3" not in rows
    # one expansion per call, against each of DP's protocols
    assert (
        "0.500 (1.00x) | 20.00 (40.00x one expansion) | 20.00 (5.00x one expansion)"
        in rows["2D Dense Policy"]
    )


def test_the_efficiency_plot_names_gaudp_by_its_dtype_and_leaves_out_the_dense_heads(tmp_path):
    """GauDP's bars carry its reconstructor's dtype (the paper's diamond sits beside them), its float32 timing
    beside it; a dense head has no DDPM call to set beside DP's. A 3-arm run alone, one of its timings
    missing, still draws (no 2-arm run: no paper diamonds)."""
    from gaudp.evaluate.plots import _efficiency_rows, efficiency_plot

    def timed(step, ddpm100, ddpm10=None):
        return {"params": 1, "train_step_s": step, "chunk_ddpm100_s": ddpm100, "chunk_ddpm10_s": ddpm10}

    run = {
        "arms": 3,
        "recon_dtype": "bfloat16",
        "results": {
            "dp": timed(0.5, 1.0, 0.1),
            "gaudp": timed(0.8, 1.25),
            "gaudp_fp32": timed(0.8, 1.6),
            "dp/large": timed(0.6, 2.0, 0.2),
            "dense2d": {"params": 1, "train_step_s": 0.5, "chunk_dense_s": 0.01},
        },
    }
    assert _efficiency_rows([run]) == [
        ("dp/large", "LargeDP", "LargeDP"),
        ("gaudp", "GauDP, reconstructor in bfloat16", "GauDP"),
        ("gaudp_fp32", "GauDP, reconstructor in float32", ""),
    ]
    assert _efficiency_rows([{**run, "recon_dtype": "float32"}])[1] == ("gaudp", "GauDP", "GauDP")
    png = efficiency_plot([run], tmp_path / "e.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert efficiency_plot([], tmp_path / "none.png") is None and not (tmp_path / "none.png").exists()


def test_a_run_with_a_bfloat16_reconstructor_shows_both_gaudp_rows():
    """policy_speed --recon-dtype bfloat16 times GauDP as rollouts run it and in float32 ("gaudp_fp32"):
    both rows appear, each named by its dtype, the paper's GauDP numbers beside the first only."""
    from gaudp.evaluate.cost_tables import efficiency_table_markdown

    def timed(step, ddpm100, ddpm10):
        return {
            "params": 8_000_000,
            "train_step_s": step,
            "chunk_ddpm100_s": ddpm100,
            "chunk_ddpm10_s": ddpm10,
        }

    run = {
        "path": "efficiency/policy_speed_cpu.json",
        "recon_dtype": "bfloat16",
        "results": {
            "dp": timed(0.5, 1.0, 0.1),
            "gaudp_fp32": timed(0.8, 1.6, 0.2),
            "gaudp": timed(0.8, 1.25, 0.125),
        },
    }
    rows = [line for line in efficiency_table_markdown(run) if line.startswith("| ") and "---" not in line][
        1:
    ]
    assert [r.split(" | ")[0] for r in rows] == [
        "| DP",
        "| GauDP, reconstructor in bfloat16",
        "| GauDP, reconstructor in float32",
    ]
    assert "| 0.80 (0.80x) | 8.00 (0.80x) | 6.5 (1.35x) | 1.28 (0.86x) |" in rows[1]
    assert rows[2].endswith("| 0.62 (0.62x) | 5.00 (0.50x) | - | - |")


def test_recon_comparisons_render_per_task_beside_the_paper(tmp_path):
    """The runner publishes <plan>/<task>/recon/compare.json; `results` tables a and b per task and view."""
    import json

    from gaudp.evaluate.tables import write_tables

    def row(psnr, ssim):
        views = ("ref", "global", "novel")
        return {
            **{f"psnr_{v}": psnr + i for i, v in enumerate(views)},
            **{f"ssim_{v}": ssim for v in views},
            **{"depth_ref": 0.012, "depth_novel": 0.034, "lpips_novel": None},
        }

    c = {
        "task": "PlaceFood-rf",
        "a": "checkpoints/recon_pretrain_cpu",
        "b": "runs/recon/PlaceFood-rf/final.ckpt",
        "episodes": [0, 1, 2, 3],
        "frames": 16,
        "table": {"a": row(9.0, 0.3), "b": row(23.0, 0.8)},
    }
    (tmp_path / "p" / "PlaceFood-rf" / "recon").mkdir(parents=True)
    (tmp_path / "p" / "PlaceFood-rf" / "recon" / "compare.json").write_text(json.dumps(c))
    md = write_tables(tmp_path)["text"].split("### Reconstruction per task")[1]
    assert "PSNR 17.918 -> 23.424" in md
    assert (
        "| pretrained: recon_pretrain_cpu | 4 (16) | 9.00 / 0.300 | 10.00 / 0.300 | 11.00 / 0.300 | 0.012 / 0.034 |"
        in md
    )
    assert (
        "| the task's: recon/PlaceFood-rf/final.ckpt | 4 (16) | 23.00 / 0.800 | 24.00 / 0.800 | 25.00 / 0.800 |"
        in md
    )
    assert "unavailable" in md


def _cell_dir(root, name, outcomes):
    """A results dir with one episodes.jsonl line per (seed, success)."""
    d = root / name
    d.mkdir()
    lines = [
        json.dumps({"seed": seed, "success": ok, "first_success_step": 9 if ok else None})
        for seed, ok in outcomes
    ]
    (d / "episodes.jsonl").write_text("\n".join(lines) + "\n")
    return str(d)


def test_each_cell_is_paired_with_its_tasks_gaudp_on_the_seeds_both_ran(tmp_path):
    """The paired table counts the seeds only one of the two solves (on the seeds both ran) and gives the exact
    McNemar p-value; a cell without its episodes at hand, or with no shared seed, has no row."""
    gaudp = {
        **_result("gaudp", "none", 2, 5),
        "path": _cell_dir(
            tmp_path, "g", [(1000, True), (1001, False), (1002, False), (1003, False), (1004, True)]
        ),
    }
    dp = {
        **_result("dp", "none", 4, 4),
        "path": _cell_dir(tmp_path, "d", [(1000, True), (1001, True), (1002, True), (1003, True)]),
    }
    far = {**_result("dp3", "none", 1, 1), "path": _cell_dir(tmp_path, "f", [(2000, True)])}
    md = build_tables([gaudp, dp, far, _result("dense2d", "none", 1, 2)])
    rows = [
        line for line in md.split("### Paired with GauDP")[1].splitlines() if line.startswith("| LiftBarrier")
    ]
    # seeds 1000-1003: DP solves 4, GauDP 1; only DP 3 (p = 2/8), only GauDP 0
    # a result naming no plan is of the folder two above it (results/<plan>/<task>/<method>)
    assert rows == [
        f"| LiftBarrier-rf | DP | {tmp_path.parent.name} | 4 | 4 | 1 | 3 | 0 | 0.25 | 0.25 |"
    ]  # one row: Holm is p
    assert "### Paired" not in build_tables([dp, far])  # no GauDP cell to pair with


def test_perturbed_cells_of_another_plan_fill_the_robustness_table_with_the_clean_cell_on_their_seeds(
    tmp_path,
):
    """Read together with the main plan's cells, a perturbed protocol gets no success table of dashes: its
    cells are rows of the robustness table, beside the clean cell counted on the perturbed cell's seeds."""
    clean = {
        **_result("dp", "none", 3, 4),
        "path": _cell_dir(tmp_path, "clean", [(1000, True), (1001, True), (1002, False), (1003, True)]),
    }
    perturbed = {
        **_result("dp", "none", 1, 2, "perturbed"),
        "robustness": ["lighting", "distractors"],
        "path": _cell_dir(tmp_path, "perturbed", [(1000, False), (1002, True)]),
    }
    md = build_tables([clean, perturbed])
    assert "protocol perturbed" not in md
    row = next(
        line for line in md.splitlines() if line.startswith("| DP | LiftBarrier-rf | lighting, distractors")
    )
    # clean on seeds 1000 and 1002: one of two; perturbed: one of two, its own interval
    assert row.split(" | ")[4] == "50% [9-91] n=2" and row.endswith("| 50% [0-100] n=2 |")


def test_a_plan_of_perturbed_cells_alone_has_no_main_plot(tmp_path):
    """The main plot draws the main protocol's clean cells only: a root holding nothing but a perturbed cell
    (the robustness plan read alone) gets no results.png (a stale one is removed), its cell the robustness
    plot; with nothing evaluated at all, the plot shows the paper's bars."""
    from gaudp.evaluate.tables import write_tables

    robust = {**_result("dense2d", "none", 35, 50, "perturbed"), "robustness": ["lighting"]}
    d = tmp_path / "plan" / "LiftBarrier-rf" / "dense2d@perturbed"
    d.mkdir(parents=True)
    (d / "results.json").write_text(json.dumps(robust))
    (tmp_path / "plan" / "results.png").write_bytes(b"stale")
    out = write_tables(tmp_path / "plan")
    assert out["robustness_plot"] is not None
    assert out["plot"] is None and not (tmp_path / "plan" / "results.png").exists()
    (tmp_path / "empty").mkdir()
    assert write_tables(tmp_path / "empty")["plot_bars"] == [
        "DP (paper)",
        "DP3(XYZ) (paper)",
        "GauDP (paper)",
    ]
    clean = tmp_path / "plan" / "LiftBarrier-rf" / "dense2d"
    clean.mkdir()
    (clean / "results.json").write_text(json.dumps(_result("dense2d", "none", 40, 50)))
    assert write_tables(tmp_path / "plan")["plot_bars"] == [
        "2D Dense Policy (paper)",
        "2D Dense Policy (ours)",
    ]


def test_ablation_cells_get_a_plot_of_their_own_beside_gaudp_and_dp(tmp_path):
    """results.png plots every method; cells of rows only the ablation and model-size tables have (an ablation,
    local GauDP, LargeDP) also get ablations.png, beside GauDP and DP (the paper's w/o Gaussian)."""
    from gaudp.evaluate.tables import write_tables

    def cell(kind, ablation, k):
        d = tmp_path / "p" / "LiftBarrier-rf" / f"{kind}-{ablation}"
        d.mkdir(parents=True)
        (d / "results.json").write_text(json.dumps(_result(kind, ablation, k, 50)))

    cell("dp", "none", 40)
    cell("gaudp", "none", 45)
    out = write_tables(tmp_path / "p")
    assert out["ablation_plot"] is None and not (tmp_path / "p" / "ablations.png").exists()
    assert out["efficiency_plot"] is None  # no policy_speed run under the root
    cell("dp", "large", 30)
    cell("gaudp", "local", 20)
    out = write_tables(tmp_path / "p")
    ours = ["DP (ours)", "GauDP (ours)", "Local GauDP (ours)", "LargeDP (ours)"]
    assert [b for b in out["plot_bars"] if b.endswith("(ours)")] == ours and out["ablation_plot"]
    assert (tmp_path / "p" / "ablations.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for name in ("dp-large", "gaudp-local"):  # those cells gone: their plot goes with them
        for f in (tmp_path / "p" / "LiftBarrier-rf" / name).iterdir():
            f.unlink()
    assert (
        write_tables(tmp_path / "p")["ablation_plot"] is None
        and not (tmp_path / "p" / "ablations.png").exists()
    )


def test_robustness_plot_needs_perturbed_results(tmp_path):
    from gaudp.evaluate.plots import robustness_plot

    clean = {**_result("dp", "none", 39, 50), "path": str(tmp_path)}
    assert robustness_plot([clean], tmp_path / "none.png") is None and not (tmp_path / "none.png").exists()
    robust = {**_result("dp", "none", 35, 50, "perturbed"), "robustness": ["lighting", "distractors"]}
    png = robustness_plot([clean, {**robust, "path": str(tmp_path)}], tmp_path / "r.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_capped_cells_are_listed_with_their_latest_success(tmp_path):
    """A cell that stopped its episodes at a step cap is named under the table, with its cap, the task's own
    limit and its latest success step; a cell that ran to the limit is not."""
    import json

    capped = _result("dp", "none", 2, 3) | {
        "task": "CameraAlignment-rf",
        "step_cap": 4.0,
        "longest_demo": 129,
        "max_steps": 516,
        "path": str(tmp_path),
    }
    rows = [(1000, True, 120), (1001, False, None), (1002, True, 387)]
    (tmp_path / "episodes.jsonl").write_text(
        "".join(json.dumps({"seed": s, "success": w, "first_success_step": k}) + "\n" for s, w, k in rows)
    )
    md = build_tables([capped, _result("gaudp", "none", 97, 100)])
    assert "| CameraAlignment-rf | DP | 4 | 129 | 516 (1500) | 387 (75% of the cap) |" in md
    assert md.count("| LiftBarrier-rf |") == 0


def test_a_damaged_or_foreign_results_file_is_an_error_naming_it(tmp_path, capsys):
    """A damaged results.json would otherwise drop its cell from the tables without a word; the cell browser
    (the web app's Results tab) skips it with a warning, so it hides no other cell."""
    import pytest

    from gaudp.errors import BadInputError
    from gaudp.evaluate.result_files import find_results

    cell = tmp_path / "LiftBarrier-rf" / "dp"
    cell.mkdir(parents=True)
    (cell / "results.json").write_text('{"task": "LiftBarrier-rf", "success_rate": 0.')
    with pytest.raises(BadInputError, match=r"dp/results.json: not a readable eval result"):
        find_results(tmp_path)
    good = tmp_path / "LiftBarrier-rf" / "dp3"
    good.mkdir()
    (good / "results.json").write_text(json.dumps(_result("dp3", "none", 3, 4)))
    assert [r["policy_kind"] for r in find_results(tmp_path, strict=False)] == ["dp3"]
    assert "dp/results.json: not a readable eval result" in capsys.readouterr().err
    (good / "results.json").unlink()
    (cell / "results.json").write_text(json.dumps(_result("dp", "none", 1, 2) | {"task": "Lift-rf"}))
    with pytest.raises(BadInputError, match=r"dp/results.json: task 'Lift-rf' is not one of LiftBarrier-rf"):
        find_results(tmp_path)
    (cell / "results.json").write_text(json.dumps(_result("dp", "none", 1, 2)))
    assert [r["successes"] for r in find_results(tmp_path)] == [1]


def test_the_efficiency_table_reads_one_plans_evaluations(tmp_path):
    """Call rates measured while two plans' cells ran do not compare, so the table takes every row from the
    plan with cells of the most of its methods: here plan a (DP and GauDP) over plan b (a faster DP alone)."""

    def cell(kind, plan, calls_per_s, hours=None):
        return {
            **_result(kind, "none", 1, 2),
            "plan": {"name": plan, "protocol": ""},
            "policy_calls_per_s": calls_per_s,
            "train_hours": hours,
            "parameters": 1_000_000,
            "device": "cpu",
        }

    md = build_tables([cell("dp", "a", 1.5), cell("gaudp", "a", 1.0, 1.25), cell("dp", "b", 4.5)])
    table = md.split("### Efficiency (Lift Barrier)")[1]
    assert "From a's LiftBarrier-rf evaluations" in table
    rows = {
        line.split(" | ")[0].strip("| "): line.split(" | ") for line in table.splitlines() if line[:2] == "| "
    }
    assert rows["DP"][4] == "1.50" and rows["GauDP"][2:5] == ["1.25", "1.28", "1.00"]
    assert rows["DP3(XYZ)"][4] == "-"  # plan a has no DP3 cell: no rate from elsewhere


def test_a_perturbed_cell_without_a_seed_in_common_gets_no_clean_count(tmp_path):
    """The robustness table's clean number is the clean cell on the perturbed cell's seeds; with no seed in
    common there is no such count, and the table says '-' rather than show other seeds' outcomes."""
    clean = {**_result("dp", "none", 2, 2), "path": _cell_dir(tmp_path, "c", [(1000, True), (1001, True)])}
    perturbed = {
        **_result("dp", "none", 0, 1, "lit"),
        "robustness": ["lighting"],
        "path": _cell_dir(tmp_path, "p", [(2000, False)]),
    }
    row = next(
        line for line in build_tables([clean, perturbed]).splitlines() if line.startswith("| DP | Lift")
    )
    assert row.split(" | ")[4] == "-"


def test_every_row_the_tables_name_is_a_variants_label():
    """The paper's rows are spelled in this module; each must be a row of the variant table (or the table's
    stand-in), or a renamed variant would leave its row silently empty."""
    from gaudp.evaluate.cost_tables import PAPER_EFFICIENCY
    from gaudp.evaluate.tables import ABLATION_ROWS, LARGE_DP_ROWS, MAIN_ROWS, PAPER_ROBUSTNESS

    labels = {v.label for v in VARIANTS}
    named = {
        *MAIN_ROWS,
        *ABLATION_ROWS,
        *LARGE_DP_ROWS,
        *PAPER_EFFICIENCY,
        *(set(PAPER_ROBUSTNESS) - {"task"}),
    }
    assert named <= labels, named - labels


def test_a_table_read_from_several_plans_names_the_plan_of_each_cell():
    """Of one method and task evaluated by two plans a table shows one cell; which plan it came from is named
    below the table (the plan with most cells by count), and nothing is said when one plan gives every cell."""

    def cell(kind, ablation, plan, n, task="LiftBarrier-rf"):
        return {**_result(kind, ablation, 1, n), "task": task, "plan": {"name": plan, "protocol": ""}}

    one = build_tables([cell("dp", "none", "main", 10), cell("gaudp", "none", "main", 10)])
    assert "Cells from" not in one
    md = build_tables(
        [
            cell("dp", "none", "main", 10),
            cell("dp", "none", "main", 10, "PlaceFood-rf"),
            cell("gaudp", "none", "main", 10),
            cell("gaudp", "none", "frames", 100),  # more episodes: this one is shown
        ]
    )
    main = md.split("### Main comparison")[1].split("###")[0]
    assert "Cells from main (2 cells), except frames: LiftBarrier-rf GauDP." in main

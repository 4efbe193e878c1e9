"""The compute ledger: work over every attempt from a job's own records, backfilled into old lines, tabled."""

import json

from gaudp.experiments.ledger import (
    backfill_ledger,
    episode_throughput,
    ledger_markdown,
    read_ledgers,
    work_of,
)


def _write_jsonl(path, rows, torn: str = ""):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(r) + "\n" for r in rows) + torn)


def test_work_sums_a_jobs_own_records_and_skips_a_torn_line(tmp_path):
    _write_jsonl(
        tmp_path / "t" / "metrics.jsonl", [{"step": i, "step_time_s": 1.5} for i in range(4)], '{"st'
    )
    assert work_of("train", tmp_path / "t") == {"steps": 4, "work_s": 6.0}
    eps = [{"seed": 1, "success": True, "wall_s": 5.0}, {"seed": 2, "success": False, "wall_s": 40.0}]
    _write_jsonl(tmp_path / "e" / "episodes.jsonl", eps)
    assert work_of("eval", tmp_path / "e") == {
        "episodes": 2,
        "work_s": 45.0,
        "success_s": 5.0,
        "failure_s": 40.0,
    }
    assert work_of("collect", tmp_path / "e") == {} and work_of("train", tmp_path / "missing") == {}


def test_backfill_fills_only_lines_without_work(tmp_path):
    _write_jsonl(tmp_path / "t" / "metrics.jsonl", [{"step": i, "step_time_s": 2.0} for i in range(3)])
    ledger = tmp_path / "ledger.jsonl"
    old = {"id": "train/A/dp", "stage": "train", "task": "A", "method": "dp", "wall_s": 1.0, "cpu_s": 1.0}
    done = {**old, "id": "train/B/dp", "work_s": 99.0}
    _write_jsonl(ledger, [old, done])
    outs = {"train/A/dp": str(tmp_path / "t"), "train/B/dp": str(tmp_path / "t")}
    assert backfill_ledger(ledger, outs) == 1
    a, b = (json.loads(x) for x in ledger.read_text().splitlines())
    assert a["work_s"] == 6.0 and a["steps"] == 3 and b["work_s"] == 99.0
    before = ledger.stat().st_mtime_ns
    assert backfill_ledger(ledger, outs) == 0 and ledger.stat().st_mtime_ns == before


def test_ledger_table_counts_core_hours_per_stage_and_cell():
    line = dict(plan="p", task="A", wall_s=0.0)
    lines = [
        {**line, "id": "collect/A", "stage": "collect", "method": None, "cpu_s": 1800.0},
        {
            **line,
            "id": "train/A/dp",
            "stage": "train",
            "method": "dp",
            "cpu_s": 600.0,
            "work_s": 7200.0,
            "steps": 8000,
        },
        {
            **line,
            "id": "eval/A/dp",
            "stage": "eval",
            "method": "dp",
            "cpu_s": 3600.0,
            "work_s": 1800.0,
            "episodes": 100,
        },
    ]
    md = ledger_markdown(lines)
    assert "| collect | 1 | 0.50 |" in md and "| train | 1 | 2.00 |" in md
    assert "| eval | 1 | 1.00 |" in md  # never less than the last attempt's CPU time
    assert "| all | 3 | 3.50 |" in md and "at least 1.75 h of wall time" in md
    assert "| p | A | dp | 2.00 | 8000 | 1.00 | 100 |" in md and "A 0.50 core-hours" in md


def test_a_training_on_two_threads_counts_both_cores_for_its_steps():
    """A training's work is its steps' wall time with `threads` cores held; a line without `threads` (written
    before they were recorded) takes them from its CPU over wall seconds."""
    from gaudp.experiments.ledger import core_seconds

    train = {"stage": "train", "work_s": 5000.0, "wall_s": 5200.0}
    assert core_seconds({**train, "threads": 2, "cpu_s": 9000.0}) == 10000.0
    assert core_seconds({**train, "cpu_s": 9000.0}) == 10000.0  # 1.73 CPU seconds a second: two threads
    assert core_seconds({**train, "cpu_s": 4000.0}) == 5000.0  # one thread, waiting for its core at times
    assert core_seconds({**train, "stage": "eval", "cpu_s": 9000.0}) == 9000.0  # episodes: summed already


def test_a_training_resumed_on_more_threads_counts_each_step_at_its_own(tmp_path):
    """1,500 steps on one thread, then the rest on two (a resume with --cores-per-job 2): each step's time
    counts at the threads it recorded, not the last attempt's."""
    from gaudp.experiments.ledger import core_seconds

    rows = [{"step": i, "step_time_s": 1.0, "threads": 1} for i in range(3)]
    rows += [{"step": i, "step_time_s": 0.5, "threads": 2} for i in range(3, 7)]
    _write_jsonl(tmp_path / "t" / "metrics.jsonl", rows)
    work = work_of("train", tmp_path / "t")
    assert work == {"steps": 7, "work_s": 5.0, "core_s": 7.0}
    # the last attempt alone (one CPU second a wall second) would say one thread: 5.0
    assert core_seconds({"stage": "train", "wall_s": 100.0, "cpu_s": 4.0, **work}) == 7.0


def test_steps_and_episodes_that_recorded_their_cpu_count_it_not_the_wait_for_a_core(tmp_path):
    """A one-thread training beside two other processes: its steps took 3 s of wall time and 1 CPU second
    each. Its core-hours are the CPU seconds (never less than its last attempt's process CPU, which also holds
    its grid cache); a training whose earlier steps lack `step_cpu_s` counts wall time."""
    from gaudp.experiments.ledger import core_seconds

    rows = [{"step": i, "step_time_s": 3.0, "step_cpu_s": 1.0, "threads": 1} for i in range(4)]
    _write_jsonl(tmp_path / "t" / "metrics.jsonl", rows)
    work = work_of("train", tmp_path / "t")
    assert work == {"steps": 4, "work_s": 12.0, "core_s": 4.0, "core_measure": "cpu"}
    line = {"stage": "train", "wall_s": 12.0, **work}
    assert core_seconds({**line, "cpu_s": 3.0}) == 4.0 and core_seconds({**line, "cpu_s": 6.5}) == 6.5
    _write_jsonl(tmp_path / "r" / "metrics.jsonl", [{"step": 0, "step_time_s": 3.0, "threads": 1}, *rows])
    assert work_of("train", tmp_path / "r") == {"steps": 5, "work_s": 15.0, "core_s": 15.0}

    eps = [{"seed": 1, "success": True, "wall_s": 5.0, "cpu_s": 2.0}]
    eps.append({"seed": 2, "success": False, "wall_s": 40.0, "cpu_s": 20.0})
    _write_jsonl(tmp_path / "e" / "episodes.jsonl", eps)
    work = work_of("eval", tmp_path / "e")
    assert work["work_s"] == 45.0 and (work["core_s"], work["core_measure"]) == (22.0, "cpu")
    assert core_seconds({"stage": "eval", "wall_s": 50.0, "cpu_s": 21.0, **work}) == 22.0


def test_episode_throughput_separates_successes_and_failures(tmp_path):
    cell = tmp_path / "A" / "dp"
    eps = [{"seed": 1000 + i, "success": i < 3, "wall_s": 10.0 if i < 3 else 90.0} for i in range(4)]
    _write_jsonl(cell / "episodes.jsonl", eps)
    (cell / "results.json").write_text(json.dumps({"task": "A"}))
    (row,) = episode_throughput(tmp_path)
    assert row["cell"] == "A/dp" and row["task"] == "A" and row["n"] == 4
    assert row["success"] == {"episodes": 3, "per_hour": 360.0, "median_s": 10.0}
    assert row["failure"] == {"episodes": 1, "per_hour": 40.0, "median_s": 90.0}
    assert row["all"]["per_hour"] == 120.0 and row["measure"] == "wall"


def test_episode_throughput_counts_cpu_seconds_where_every_episode_has_them(tmp_path):
    """A loaded machine stretches wall time, not CPU time: a cell whose episodes all recorded cpu_s is
    measured in it; one line without it and the cell falls back to wall seconds for every episode."""
    eps = [{"seed": 1, "success": True, "wall_s": 30.0, "cpu_s": 12.0}]
    eps.append({"seed": 2, "success": False, "wall_s": 90.0, "cpu_s": 36.0})
    _write_jsonl(tmp_path / "A" / "dp" / "episodes.jsonl", eps)
    _write_jsonl(
        tmp_path / "A" / "dp3" / "episodes.jsonl", [*eps, {"seed": 3, "success": True, "wall_s": 60.0}]
    )
    cpu, wall = episode_throughput(tmp_path)
    assert (cpu["cell"], cpu["measure"], wall["cell"], wall["measure"]) == ("A/dp", "cpu", "A/dp3", "wall")
    assert cpu["success"] == {"episodes": 1, "per_hour": 300.0, "median_s": 12.0}
    assert cpu["failure"] == {"episodes": 1, "per_hour": 100.0, "median_s": 36.0}
    assert wall["success"] == {"episodes": 2, "per_hour": 80.0, "median_s": 45.0}


def test_a_job_counts_once_when_merged_branches_hold_two_of_its_lines(tmp_path):
    """Two runners' branches merged by union: one side backfilled a line the other kept as it was."""
    old = {"id": "train/A/dp", "stage": "train", "task": "A", "method": "dp", "wall_s": 5.0, "cpu_s": 4.0}
    old["finished"] = "2026-12-17T10:00:00"
    backfilled = {**old, "work_s": 7200.0, "steps": 8000}
    other = {**old, "id": "eval/A/dp", "stage": "eval", "finished": "2026-12-17T11:00:00"}
    _write_jsonl(tmp_path / "p" / "ledger.jsonl", [old, other, backfilled, old])
    lines = read_ledgers(tmp_path)
    assert sorted(x["id"] for x in lines) == ["eval/A/dp", "train/A/dp"]
    assert next(x for x in lines if x["id"] == "train/A/dp")["work_s"] == 7200.0

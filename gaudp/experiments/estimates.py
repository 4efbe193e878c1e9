"""What a job is expected to cost, for the runner's ETA and dry run, from what alike jobs cost before: the
committed ledgers' lines (results/<plan>/ledger.jsonl of every plan) and the lines of the jobs this run has
finished. Estimates only: nothing is scheduled by them."""

from __future__ import annotations

import statistics

from gaudp.experiments.jobs import STAGES, Job
from gaudp.experiments.ledger import core_seconds
from gaudp.experiments.progress import kept_fraction


class Estimates:
    def __init__(self, history: list[dict]) -> None:
        self.history = history  # ledger lines, each with its plan's name

    def learn(self, line: dict) -> None:
        """A job this run has just finished: its line informs the estimates from now on."""
        self.history.append(line)

    def fresh_s(self, job: Job) -> float:
        """A job's expected wall seconds run from its start: the median of the most alike measured jobs (each
        at its work over every attempt, which is what a fresh run costs; among equally alike lines, those that
        counted their CPU seconds). Alike, best first: the same stage, task and method; for an evaluation the
        same task (its episode lengths and failures set its time), for the other stages the same method; the
        same stage; else the stage's own rough estimate (jobs.STAGES). An evaluation's is scaled to its episode
        count, a training's or finetune's given --steps to them. The lines are core-seconds, so the estimate is
        divided by the cores the job holds (an evaluation's workers, a training's threads): ideal scaling,
        which a training on two threads misses by about a quarter when its alike lines ran on one."""
        j = job
        episodes = j.protocol.get("episodes")
        steps = int(j.argv[j.argv.index("--steps") + 1]) if "--steps" in j.argv else None
        per_step = j.stage in ("train", "recon")

        def cost(line: dict) -> float:
            """An eval's at this job's episode count; a training's or finetune's at its --steps where the line
            logged its steps. A line of neither steps nor a minute's work (a run resumed at its last step)
            says nothing of a training's cost and counts 0."""
            if per_step:
                done = line.get("steps")
                if done and steps:
                    return core_seconds(line) * steps / done
                return core_seconds(line) if done or core_seconds(line) >= 60 else 0.0
            per = line.get("episodes") if j.stage == "eval" and episodes else None
            return core_seconds(line) * (episodes / per if per else 1.0)

        tiers = [
            [(line, cost(line)) for line in self.history if line.get("stage") == j.stage and keep(line)]
            for keep in (
                lambda line: (line.get("task"), line.get("method")) == (j.task, j.method),
                (lambda line: line.get("task") == j.task)
                if j.stage == "eval"
                else (lambda line: line.get("method") == j.method),
                lambda line: True,
            )
        ]
        for lines in tiers:
            # lines that counted their CPU seconds first: wall time counts any wait for a busy core too
            cpu = [c for line, c in lines if c > 0 and line.get("core_measure") == "cpu"]
            seconds = cpu or [c for _, c in lines if c > 0]
            if seconds:
                return statistics.median_high(seconds) / j.cores
        return STAGES[j.stage].estimate_s / j.cores

    def todo_s(self, job: Job) -> float:
        """A job's expected wall seconds from where it would start now: fresh_s less the share of it an
        earlier attempt left on disk (a training's checkpoint, an evaluation's finished episodes)."""
        return self.fresh_s(job) * (1.0 - kept_fraction(job))

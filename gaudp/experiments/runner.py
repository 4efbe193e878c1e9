"""Run a plan's jobs: up to N at once, each after the jobs it waits for, skipping the finished ones.

Idempotent and resumable by construction:
- a job is finished when its done marker W/jobs/<id>.json exists (an evaluation also when its committed
  results match the protocol: `published`); the marker is written atomically after the command exits 0, so a
  job killed at any point has none and runs again;
- every command resumes its own work (stores, checkpoints, episode logs), so running a job again finishes
  it instead of redoing it;
- children get SIGKILL when the runner dies (PR_SET_PDEATHSIG), so no orphan writes behind a rerun; a
  runner stopped by Ctrl-C or SIGTERM stops at its next poll (never while publishing or committing) and gives
  its running jobs SIGTERM and one shared grace period, in which a training writes a checkpoint of the step
  it is on (gaudp.training.interrupt); a second Ctrl-C stops it at once;
- a job runs under an exclusive lock (W/jobs/<id>.lock, flock), so two runners on one work directory (two
  `--only` selections that share a store or a training) never run the same job at once: the second waits
  for the first's marker. The lock dies with the process that held it, so a killed runner leaves none.

When an eval finishes, its small result files (results.json, episodes.jsonl) are copied to
results/<plan>/<task>/<method>/ (gaudp.experiments.publish) with the cell's compute (wall and CPU seconds of
every job the cell needed, and its work over every attempt: gaudp.experiments.ledger), and a line per
finished job goes to results/<plan>/ledger.jsonl. With commit=True those files are committed at once, so no
finished cell is ever lost to a lost machine.
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from gaudp.errors import BadInputError, GaudpError
from gaudp.experiments.engines import make_engine, usable_cores
from gaudp.experiments.estimates import Estimates
from gaudp.experiments.jobs import STAGES, Job, build_jobs, reliance_file, spread_over_cores
from gaudp.experiments.ledger import backfill_ledger, read_ledger_lines, read_ledgers, work_of
from gaudp.experiments.markers import lock_path, log_path, marker_path, try_lock
from gaudp.experiments.plan import Plan
from gaudp.experiments.progress import job_progress
from gaudp.experiments.publish import (
    commit_results,
    export_in_place,
    publish_cell,
    publish_compare,
    publish_reliance,
    read_json,
    uncommitted_files,
)
from gaudp.io import atomic_write_json
from gaudp.training.interrupt import StopBetweenSteps


def _recipe_difference(job: Job, path: Path, rec: dict) -> str | None:
    """How the optimisation recipe behind a training's summary.json (its run's config.json) or an evaluation's
    results.json (`rec`, already read from `path`) differs from the plan's ("train.lr is 0.0001, the plan's
    0.001"); None when it agrees or was not recorded (a result saved before recipes were, trained by a plan
    that had one recipe)."""
    if not job.train_recipe:
        return None
    from gaudp.policy.trainer import recipe_difference

    if job.stage == "train":
        config = path.parent / "config.json"
        recorded = read_json(config).get("train") if config.exists() else None
    else:
        recorded = rec.get("train_recipe")
    return recipe_difference(recorded, job.train_recipe, "the plan's") if recorded else None


def _add_with_deps(roots: list[str], states: dict[str, JobState], needed: set[str]) -> None:
    """Add the unfinished `roots` and every unfinished job they wait for to `needed`."""
    stack = list(roots)
    while stack:
        jid = stack.pop()
        if jid in needed or states[jid].status == "done":
            continue
        needed.add(jid)
        stack += states[jid].job.deps


@dataclass
class JobState:
    job: Job
    status: str = "queued"  # queued | running | elsewhere (another runner holds its lock) | done | failed
    # | blocked (it waits for a failed job)
    started: float = 0.0
    wall_s: float = 0.0
    cpu_s: float = 0.0
    handle: object = None
    published: bool = False  # done because its result files are committed, not by a marker here
    lock: int | None = None  # the fd of the job's lock while this runner runs it
    # the mtime (ns) of a marker found at start that does not make it done (recipe, checkout): one written
    # since (another runner finished the job) has another
    stale_marker: int | None = None


@dataclass
class RunReport:
    done: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    stopped: str | None = None  # the signal (SIGINT, SIGTERM) that stopped the run before its end


class Runner:
    """Schedules a plan's jobs on an engine; see the module docstring for the guarantees."""

    def __init__(
        self,
        plan: Plan,
        workdir: str | os.PathLike,
        results_root: str | os.PathLike = "results",
        jobs: int | None = None,
        engine: str = "local",
        commit: bool = False,
        only: Callable[[Job], bool] | None = None,
        cores_per_job: int = 1,
    ) -> None:
        if jobs is not None and jobs < 1:
            raise BadInputError(f"expected >= 1, got {jobs}", field="jobs")
        if cores_per_job < 1:
            raise BadInputError(f"expected >= 1, got {cores_per_job}", field="cores-per-job")
        self.plan = plan
        self.workdir = Path(workdir)
        self.results = Path(results_root) / plan.name
        self.slots = jobs or max(1, usable_cores() // cores_per_job)
        self.cores_per_job = cores_per_job
        self.commit = commit
        self.all_jobs = {
            jid: spread_over_cores(j, cores_per_job) for jid, j in build_jobs(plan, self.workdir).items()
        }
        # the committed ledgers' jobs, for estimates before this run has measured any
        self.estimates = Estimates(read_ledgers(results_root) if Path(results_root).is_dir() else [])
        self.engine = make_engine(engine, self.workdir)
        wanted = {j.id for j in self.all_jobs.values() if only is None or only(j)}
        for jid in list(wanted):  # a selected job brings the jobs it waits for
            stack = [jid]
            while stack:
                for d in self.all_jobs[stack.pop()].deps:
                    if d not in wanted:
                        wanted.add(d)
                        stack.append(d)
        states = {jid: JobState(j) for jid, j in self.all_jobs.items() if jid in wanted}
        for st in states.values():
            m = marker_path(self.workdir, st.job.id)
            exported = st.job.stage not in ("export", "export-recon") or export_in_place(st.job.out)
            marked = m.exists() and exported  # an export lives in the checkout: another checkout must redo it
            # a marker of another recipe or protocol proves nothing; committed results of this one still do
            outdated = (self._stale(st.job) or self._other_protocol(st.job, m)) if marked else None
            if marked and not outdated:
                rec = read_json(m)
                st.status, st.wall_s, st.cpu_s = "done", rec.get("wall_s", 0.0), rec.get("cpu_s", 0.0)
            elif self._published(st.job):
                st.status, st.published = "done", True
            elif outdated:  # it runs again: say why (the job's own command resumes or refuses its output)
                print(f"warning: {st.job.id}: {outdated}", file=sys.stderr)
            if m.exists() and st.status != "done":  # a marker that proves nothing here
                st.stale_marker = m.stat().st_mtime_ns
        # only what an unfinished cell (eval, export, or a job --only names) waits for runs: on a fresh
        # machine (no work directory) the committed cells stay done and their stores and trainings are not
        # rebuilt, and a cell with a fixed checkpoint needs no store (unless a step cap is derived from it)
        explicit = {jid for jid, j in self.all_jobs.items() if only is not None and only(j)}
        needed: set[str] = set()
        stack = [
            jid
            for jid, st in states.items()
            if st.status != "done"
            and st.job.stage != "reliance"  # a reliance never brings a training: it rides (below)
            and (jid in explicit or st.job.stage in ("eval", "export", "recon-compare"))
        ]
        _add_with_deps(stack, states, needed)
        _add_with_deps(self._riders(states, needed), states, needed)  # reliance rides along with those
        self.states = {jid: st for jid, st in states.items() if st.status == "done" or jid in needed}

    @staticmethod
    def _riders(states: dict[str, JobState], needed: set[str]) -> list[str]:
        """Unfinished reliance jobs whose trainings are done or needed (or that have none: a fixed
        checkpoint): measured whenever their policy is on this machine, and never the reason a policy is
        trained, even when --only names them (`--only 'reliance/T/*'` measures the cells of T trained here)."""
        return [
            jid
            for jid, st in states.items()
            if st.job.stage == "reliance"
            and st.status != "done"
            and all(
                states[d].status == "done" or d in needed
                for d in st.job.deps
                if d in states and states[d].job.stage == "train"
            )
        ]

    @staticmethod
    def _stale(job: Job) -> str | None:
        """Why a finished training or evaluation is redone: its output is of another recipe than the plan's
        (the recipe changed since it ran). Another parameter count: the trainer and eval refuse until the old
        run is moved aside, so the reason names it. Fewer training steps than the plan's: the training
        resumes to them; more, or an evaluation of a policy trained for another number: moved aside. None
        when it stands."""
        if job.stage not in ("train", "eval"):
            return None
        path = Path(job.out) / ("summary.json" if job.stage == "train" else "results.json")
        if not path.exists():
            return None
        rec = read_json(path)
        other_recipe = _recipe_difference(job, path, rec)
        if other_recipe:
            return f"{path} is of a policy whose {other_recipe}; move {job.out} aside to redo it"
        want = job.protocol.get("parameters")
        got = rec.get("trainable_parameters" if job.stage == "train" else "parameters")
        if want is not None and got is not None and got != want:
            return (
                f"{path} is of a policy with {got:,} parameters, the plan's recipe has {want:,}; "
                f"move {job.out} aside to redo it"
            )
        trained = rec.get("step" if job.stage == "train" else "train_step")
        if not job.steps or trained is None or int(trained) == job.steps:
            return None
        if job.stage == "train" and int(trained) < job.steps:
            return (
                f"{path}: trained {int(trained):,} steps, the plan's recipe {job.steps:,}; it resumes to them"
            )
        return (
            f"{path} is of a policy trained {int(trained):,} steps, the plan's recipe {job.steps:,}; "
            f"move {job.out} aside to redo it"
        )

    @staticmethod
    def _other_protocol(job: Job, marker: Path) -> str | None:
        """Why a marker proves nothing when it was written under another protocol (the plan's episodes,
        seeds, steps or recipe changed since the job ran): the job runs again, and its command resumes or
        refuses its old output. A marker that records no protocol stands (None)."""
        recorded = read_json(marker).get("protocol")
        if recorded is None or recorded == job.protocol:
            return None
        return f"done under {recorded}, the plan now asks {job.protocol}; it runs again"

    def _published(self, job: Job) -> bool:
        """An eval whose result files are committed under results/ with the same protocol (episodes, seeds,
        denoising steps, step limit or cap, and for a trained cell the policy's parameter count and training
        steps; an uncapped eval stands for a capped one) is done, whatever the work directory holds; an export
        is done when its checkpoint is in place."""
        if job.stage == "export":
            return export_in_place(job.out)
        if job.stage == "reliance":
            path = reliance_file(self.results, job.task, job.method)
            return path.exists() and all(read_json(path).get(k) == v for k, v in job.protocol.items())
        if job.stage == "recon-compare":  # published by this version of compare
            from gaudp.recon.compare import COMPARE_FORMAT

            path = self.results / job.task / "recon" / "compare.json"
            return path.exists() and read_json(path).get("format") == COMPARE_FORMAT
        if job.stage != "eval":
            return False
        res = self.results / job.task / Path(job.out).name / "results.json"
        from gaudp.evaluate.episode_log import has_episode_log  # (the evaluate package imports the simulator)

        if not res.exists() or not has_episode_log(res.parent):
            return False
        r = read_json(res)
        if job.steps and r.get("train_step") is not None and int(r["train_step"]) != job.steps:
            return False  # a policy trained for another number of steps than the plan's recipe
        if _recipe_difference(job, res, r):
            return False  # trained with another batch size, learning rate, ...
        want = dict(job.protocol)
        if "step_cap" in want and r.get("step_cap") is None and r.get("max_steps") is None:
            del want["step_cap"]  # ran to the task's own limit: the capped outcomes and more
            self._warn_if_cap_changes_outcomes(job, res.parent)
        return r.get("task") == job.task and all(r.get(k) == v for k, v in want.items())

    def _warn_if_cap_changes_outcomes(self, job: Job, cell: Path) -> None:
        """An uncapped result standing for a capped protocol: say so when its store is here to give the cap
        and a success came at or after it (the cell's rate is then the uncapped one, above the capped)."""
        from gaudp.data import EpisodeStore
        from gaudp.errors import GaudpError
        from gaudp.evaluate.episode_log import EPISODES_FILE, read_episodes
        from gaudp.evaluate.step_cap import cap_for_store, outcomes_kept

        try:
            store = EpisodeStore.open(self.workdir / "data" / job.task)
            cap, _ = cap_for_store(job.protocol["step_cap"], store, job.task)
        except GaudpError:
            return  # no store on this machine: nothing to derive the cap from
        if cap is not None and not outcomes_kept(read_episodes(cell / EPISODES_FILE)[0], cap):
            print(
                f"warning: {job.id}: the committed result ran to the task's limit and has successes at or "
                f"after the {cap}-step cap; it stands with its uncapped rate",
                file=sys.stderr,
            )

    # -- queries ----------------------------------------------------------------------------------
    def ready(self) -> list[JobState]:
        """Queued jobs whose dependencies are done: the stages that finish a cell first (an eval, an export,
        a comparison: its results are committed the sooner, and a stopped run loses no finished work),
        then the rest in plan order."""
        ready = [
            s
            for s in self.states.values()
            if s.status == "queued" and all(self._dep_done(d) for d in s.job.deps)
        ]
        return sorted(ready, key=lambda s: not STAGES[s.job.stage].finishes_cell)  # stable: plan order

    def _dep_done(self, jid: str) -> bool:
        st = self.states.get(jid)
        return st is not None and st.status == "done"

    def blocked_by_failure(self) -> list[JobState]:
        failed = {jid for jid, s in self.states.items() if s.status == "failed"}
        out, changed = [], True
        while changed:
            changed = False
            for s in self.states.values():
                if s.status == "queued" and any(d in failed for d in s.job.deps):
                    failed.add(s.job.id)
                    out.append(s)
                    changed = True
                    s.status = "blocked"
        return out

    def left_s(self, st: JobState) -> float:
        """A running job's remaining wall seconds: a training's or an evaluation's from its own progress where
        it has logged some (it may have resumed), else the estimate less the time it has run."""
        progress = job_progress(st.job, since=st.started)
        if progress is not None:
            return progress.left_s
        return max(0.0, self.estimates.todo_s(st.job) - (time.time() - st.started))

    def pace(self) -> float:
        """This machine's pace against the ledgers' (above 1: slower): the median, over the running trainings
        that have logged steps, of their length at the pace of their last steps over their estimate; 1 where
        none has. The committed ledgers come from other machines, and machines of one kind can differ by
        about 2x, so the queued jobs' estimates are scaled by it."""
        ratios = []
        for st in self.states.values():
            if st.status != "running" or st.job.stage != "train":
                continue
            progress = job_progress(st.job, since=st.started)
            estimate = self.estimates.fresh_s(st.job)
            if progress is None or progress.total <= progress.done or estimate <= 0:
                continue
            per_step = progress.left_s / (progress.total - progress.done)
            ratios.append(per_step * progress.total / estimate)
        return statistics.median(ratios) if ratios else 1.0

    def eta_s(self) -> float:
        """Remaining wall seconds if the slots stay full: queued and running work over the slot count, the
        queued at this machine's pace."""
        left = self.pace() * sum(
            self.estimates.todo_s(s.job) for s in self.states.values() if s.status in ("queued", "elsewhere")
        )
        left += sum(self.left_s(s) for s in self.states.values() if s.status == "running")
        return left / self.slots

    # -- running ----------------------------------------------------------------------------------
    def run(
        self,
        on_change: Callable[[Runner], None] | None = None,
        poll_s: float = 1.0,
        heartbeat_s: float | None = None,
    ) -> RunReport:
        """Run the selected jobs to the end. on_change is called after every change of a job's status, and
        every heartbeat_s seconds without one (a log that shows a long training's progress)."""
        report = RunReport(skipped=[jid for jid, s in self.states.items() if s.status == "done"])
        ledger = self.results / "ledger.jsonl"
        outs = {jid: j.out for jid, j in self.all_jobs.items() if j.out}
        if ledger.exists() and backfill_ledger(ledger, outs) and self.commit:
            commit_results([ledger], f"results {self.plan.name}: ledger work over every attempt")
        self._republish_unpublished()
        self._record_published_here()
        if self.commit:
            self._commit_leftovers()
        self._last_change = time.time()
        if on_change:
            user_callback = on_change

            def on_change(r: Runner) -> None:
                r._last_change = time.time()
                user_callback(r)

        running: list[JobState] = []
        # Ctrl-C / SIGTERM end the loop at its next poll, so a cell is never left half published or committed
        stop = StopBetweenSteps()
        try:
            while True:
                if stop.signal_name is not None:
                    report.stopped = stop.signal_name
                    break
                for st in list(running):
                    res = self.engine.poll(st.handle)
                    if res is None:
                        continue
                    running.remove(st)
                    rc, cpu = res
                    st.wall_s, st.cpu_s = time.time() - st.started, cpu
                    if rc == 0 and self._finished(st):
                        report.done.append(st.job.id)
                    else:
                        st.status = "failed"
                        report.failed.append(st.job.id)
                    self._unlock(st)  # after its marker: a waiting runner then finds the job done
                    if on_change:
                        on_change(self)
                for st in [s for s in self.states.values() if s.status == "elsewhere"]:
                    if self._done_elsewhere(st):
                        report.skipped.append(st.job.id)
                    elif self._lock_free(st):
                        st.status = "queued"  # its other runner stopped before finishing it
                    else:
                        continue
                    if on_change:
                        on_change(self)
                for st in self.ready():
                    if len(running) >= self.slots or stop.signal_name is not None:
                        break
                    if self._done_elsewhere(st):
                        report.skipped.append(st.job.id)
                    elif (lock := try_lock(lock_path(self.workdir, st.job.id))) is None:
                        st.status = "elsewhere"
                    elif self._done_elsewhere(st):  # finished and unlocked between the check and the lock
                        os.close(lock)
                        report.skipped.append(st.job.id)
                    else:
                        st.job = self._with_idle_cores(st, running)
                        st.lock, st.status, st.started = lock, "running", time.time()
                        st.handle = self.engine.start(st.job, log_path(self.workdir, st.job.id))
                        running.append(st)
                    if on_change:
                        on_change(self)
                self.blocked_by_failure()
                if (
                    not running
                    and not self.ready()
                    and not any(s.status == "elsewhere" for s in self.states.values())
                ):
                    break
                if on_change and heartbeat_s and time.time() - self._last_change >= heartbeat_s:
                    on_change(self)
                time.sleep(poll_s)
        finally:
            try:
                self.engine.stop([st.handle for st in running])  # SIGTERM: trainings checkpoint their step
                for st in self.states.values():
                    self._unlock(st)
            finally:
                stop.restore()
        return report

    def _with_idle_cores(self, st: JobState, running: list[JobState]) -> Job:
        """The job to start: an evaluation that starts with nothing else left to start takes the slots that
        would stay idle as more worker processes (disjoint seeds: the same episodes, sooner). A plan's last
        cells are often its longest, their failed episodes running to the cap. A queued reliance measurement
        does not count (it takes seconds)."""
        job = st.job
        if job.stage != "eval" or "--workers" not in job.argv:
            return job
        if any(
            o is not st and o.status == "queued" and o.job.stage != "reliance" for o in self.states.values()
        ):
            return job
        idle = self.slots - len(running) - 1
        return spread_over_cores(job, job.cores + idle * self.cores_per_job) if idle > 0 else job

    def _republish_unpublished(self) -> None:
        """Evals done here (a marker) whose cell is missing under results/ (a commit that failed, a checkout
        reset): their result files are published and committed again, so no finished cell is lost."""
        changed = []
        for st in self.states.values():
            job = st.job
            cell = self.results / job.task / Path(job.out).name / "results.json"
            if (
                job.stage == "eval"
                and st.status == "done"
                and not st.published
                and not cell.exists()
                and (Path(job.out) / "results.json").exists()
            ):
                changed += publish_cell(self.results, self.plan, job, self.cell_compute(job.id))
        if changed and self.commit:
            commit_results(changed, f"results {self.plan.name}: cells finished here, published again")

    def _record_published_here(self) -> None:
        """Evals run here whose cell is published but that have no ledger line and no marker: a runner stopped
        between publishing a cell and recording it. Their ledger line (the work their episodes record; the
        stopped process's wall and CPU seconds are gone) and marker are written now."""
        ledger = self.results / "ledger.jsonl"
        recorded = {str(r.get("id")) for r in read_ledger_lines(ledger)}
        for st in self.states.values():
            job = st.job
            if (
                job.stage == "eval"
                and st.published
                and job.id not in recorded
                and not marker_path(self.workdir, job.id).exists()
                and (Path(job.out) / "results.json").exists()
            ):
                rec = {"id": job.id, "stage": job.stage, "task": job.task, "method": job.method}
                rec |= {"finished": time.strftime("%Y-%m-%dT%H:%M:%S"), **work_of(job.stage, job.out)}
                self._append_ledger(rec)
                atomic_write_json(marker_path(self.workdir, job.id), {**rec, "protocol": job.protocol})

    def _append_ledger(self, rec: dict) -> Path:
        """One finished job's line in results/<plan>/ledger.jsonl (its command and protocol stay in its marker)."""
        self.results.mkdir(parents=True, exist_ok=True)
        ledger = self.results / "ledger.jsonl"
        line = json.dumps({k: v for k, v in rec.items() if k not in ("argv", "engine", "protocol")}) + "\n"
        with open(ledger, "ab+") as fh:
            # a torn last line (a kill mid-write) must not swallow this one: start it on a line of its own
            end = fh.seek(0, os.SEEK_END)
            if end:
                fh.seek(end - 1)
                if fh.read(1) != b"\n":
                    line = "\n" + line
            fh.write(line.encode())  # one write in append mode: two runners' lines never interleave
        return ledger

    def _commit_leftovers(self) -> None:
        """Commit what a stopped runner, or an earlier failed commit, left uncommitted (results/<plan>/ is the
        runners' own). Beside a second runner on the plan this can take a cell it is still publishing, its
        episodes.jsonl before its results.json: harmless, as a cell counts as published from results.json,
        which that runner commits itself."""
        if not self.results.is_dir():
            return
        if paths := uncommitted_files(self.results):
            commit_results(paths, f"results {self.plan.name}: files a stopped runner left uncommitted")

    def _done_elsewhere(self, st: JobState) -> bool:
        """Another runner on this work directory finished the job since this one started: take its marker."""
        m = marker_path(self.workdir, st.job.id)
        if not m.exists() or m.stat().st_mtime_ns == st.stale_marker:
            return False
        if st.job.stage in ("export", "export-recon") and not export_in_place(st.job.out):
            return False  # exported into another checkout: this one still needs its own
        rec = read_json(m)
        if rec.get("protocol") not in (None, st.job.protocol):  # another plan's version finished it
            return False
        st.status, st.wall_s, st.cpu_s = "done", rec.get("wall_s", 0.0), rec.get("cpu_s", 0.0)
        return True

    def _lock_free(self, st: JobState) -> bool:
        lock = try_lock(lock_path(self.workdir, st.job.id))
        if lock is not None:
            os.close(lock)
        return lock is not None

    @staticmethod
    def _unlock(st: JobState) -> None:
        if st.lock is not None:
            os.close(st.lock)
            st.lock = None

    def _finished(self, st: JobState) -> bool:
        """Finish a job whose command exited 0; False (the job failed, the others run on) where its results
        cannot be published, with the reason on stderr."""
        try:
            self._finish(st)
        except (GaudpError, OSError, KeyError, TypeError, ValueError) as e:  # a result file not as written
            print(f"error: {st.job.id}: its results were not published: {e!r}", file=sys.stderr)
            st.status = "failed"
            return False
        return True

    def _finish(self, st: JobState) -> None:
        job = st.job
        st.status = "done"
        rec = {
            "id": job.id,
            "stage": job.stage,
            "task": job.task,
            "method": job.method,
            "argv": job.argv,
            "wall_s": round(st.wall_s, 1),
            "cpu_s": round(st.cpu_s, 1),
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "engine": self.engine.name,
            "protocol": job.protocol,
            **work_of(job.stage, job.out),  # compute over every attempt, from the job's own records
            **({"threads": job.threads} if job.stage in ("train", "recon") else {}),
        }
        # its result files first: one that cannot be published (unreadable, measured under other settings)
        # fails this job alone, before it has a ledger line or a marker
        changed = []
        if job.stage == "eval":
            changed += publish_cell(self.results, self.plan, job, self.cell_compute(job.id, rec))
        if job.stage == "recon-compare":
            changed += publish_compare(self.results, self.plan, job)
        if job.stage == "reliance":
            changed += publish_reliance(self.results, self.plan, job)
        changed.insert(0, self._append_ledger(rec))
        self.estimates.learn({**rec, "plan": self.plan.name})
        atomic_write_json(marker_path(self.workdir, job.id), rec)  # last: the job counts as done from here
        if self.commit:
            # the job is done whatever git says: a commit that fails leaves its files for the next one
            try:
                committed = commit_results(changed, f"results {self.plan.name}: {job.id}")
            except OSError as e:  # git itself missing or unrunnable
                print(f"warning: {job.id}: not committed ({e}); its files are on disk", file=sys.stderr)
                committed = False
            if committed:
                self._commit_leftovers()  # and whatever an earlier failed commit left behind

    def cell_compute(self, eval_id: str, own: dict | None = None) -> dict:
        """Wall and CPU seconds of every finished job a cell's eval needed, by stage (shared jobs included);
        `own`: the eval's record when it has just finished (its marker is written after the cell)."""
        need, stack = set(), [eval_id]
        while stack:
            jid = stack.pop()
            if jid in need or jid not in self.all_jobs:
                continue
            need.add(jid)
            stack += self.all_jobs[jid].deps
        out: dict[str, dict] = {}
        for jid in sorted(need):
            st = self.states.get(jid)
            if st is not None and st.status == "done":
                m = marker_path(self.workdir, jid)
                if jid == eval_id and own is not None:
                    work = own.get("work_s")
                else:
                    work = read_json(m).get("work_s") if m.exists() else None
                out[self.all_jobs[jid].stage] = {
                    "wall_s": round(st.wall_s, 1),
                    "cpu_s": round(st.cpu_s, 1),
                    **({"work_s": work} if work is not None else {}),
                }
        return out

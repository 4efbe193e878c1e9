"""Stopping a run between steps: Ctrl-C (SIGINT) or SIGTERM asks the loop to finish its step, write a
checkpoint of that step and stop, so a rerun resumes where it stopped instead of at the last periodic
checkpoint (500 steps of a `cpu` policy training are 5-15 minutes). The experiment runner stops the same way,
between polls (gaudp.experiments.runner), never in the middle of publishing or committing a cell.

The loops resume bit for bit from any step (the policy loop keys its batches and noise by the step, the
reconstructor loops save their generator with each checkpoint), so a checkpoint off the periodic schedule is
as good as one on it. A Ctrl-C after a request stops at once, as Python does by default: every checkpoint is
written atomically, so that loses the step, never the run. SIGTERM never forces: a supervisor that sends it
after the terminal's Ctrl-C reached the loop (the experiment runner stopping its jobs) only repeats the
request. What runs before the first step (deriving GauDP's grids, fitting the normaliser, rendering scenes)
stops at once; each of those resumes its own work.
"""

from __future__ import annotations

import signal
import threading
from pathlib import Path

from gaudp.errors import GaudpError

#: exit status of a run stopped this way (the shell's for SIGINT), which tells it from a failed run
INTERRUPTED_EXIT = 130


class TrainingInterrupted(GaudpError):
    """A signal stopped the run after a step; its checkpoint of that step is written and the run resumes.
    Not bad input: a GaudpError so that the CLI prints it as one line, after "stopped:", and exits 130."""

    exit_code = INTERRUPTED_EXIT
    label = "stopped"


class StopBetweenSteps:
    """SIGINT and SIGTERM handlers that record the request in `signal_name` instead of stopping the process;
    a loop asks checkpoint_due and stop_if_asked after each step, and calls restore() when it ends.

    Off the main thread (no handler can be installed there) or with enabled=False (a multi-process run, whose
    ranks must stop on the same step) nothing is installed and the request never fires; a signal the process
    ignores (SIG_IGN, as a background job of a script ignores SIGINT) stays ignored.
    """

    def __init__(self, enabled: bool = True) -> None:
        self.signal_name: str | None = None
        self._stopping = False
        self._before: dict = {}
        if enabled and threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                if signal.getsignal(s) is not signal.SIG_IGN:
                    self._before[s] = signal.signal(s, self._on_signal)

    def _on_signal(self, signum: int, _frame) -> None:
        if signum == signal.SIGINT and self.signal_name is not None:
            raise KeyboardInterrupt  # a Ctrl-C after the request: now
        self.signal_name = self.signal_name or signal.Signals(signum).name

    def restore(self) -> None:
        """The handlers from before; SIG_DFL where the one before was installed outside Python (None)."""
        for s, handler in self._before.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)
        self._before = {}

    def checkpoint_due(self, step: int, every: int, last: int) -> bool:
        """The loop's checkpoint rule: every `every` steps, the last step, and the step a signal stops. The
        answer holds for stop_if_asked: a signal that comes after it stops the run after the next step."""
        self._stopping = self.signal_name is not None
        return step % every == 0 or step == last or self._stopping

    def stop_if_asked(self, run_dir: Path, step: int, last: int, checkpoint: Path) -> None:
        """After the step's checkpoint: raise TrainingInterrupted if checkpoint_due saw a signal (a run at its
        last step just ends)."""
        if self._stopping and step < last:
            raise TrainingInterrupted(
                f"{run_dir}: {self.signal_name} after step {step:,}; its checkpoint {checkpoint.name} is "
                "written (rerun the same command to resume)"
            )

"""Train agents from the command line: ``python -m experiments.run key=value ...``.

``main`` reads straight down: parse the words into a plan, check the resources, look
at the output folder, open it, train each run, report. ``--help`` lists every key.
The runs checkpoint after the warm-up and after every chunk; rerunning the same command
resumes an interrupted run, and prints the summary of a finished one. Exit codes: 0
done, 2 bad input, 3 non-finite loss, 4 another process of a multi-process run lost,
128 + the signal when stopped (130 Ctrl-C, 143 SIGTERM).
"""

from __future__ import annotations

import contextlib
import os
import shlex
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import IO

import jax

from experiments.command import folder, plots, report
from experiments.command.args import HelpRequested
from experiments.command.plan import Plan, parse_plan
from experiments.command.usage import help_text
from ipblr_jax.harness import distributed, resources
from ipblr_jax.harness.runner import Callbacks, Interrupted, NonFiniteLoss, Run

EXIT_USAGE = 2
EXIT_NONFINITE = 3
EXIT_PEER_LOST = 4


class UsageError(ValueError):
    """Input found bad only once training started (a checkpoint that does not fit)."""


class StopRequests:
    """SIGINT and SIGTERM set a flag that the run polls, also while a compiled call
    runs: the run stops within a fraction of a second, and the last checkpoint (of the
    last finished chunk) is kept. A second signal raises ``KeyboardInterrupt``."""

    def __init__(self):
        self.signum: int | None = None
        self.previous: dict = {}

    def __enter__(self) -> StopRequests:
        for signum in (signal.SIGINT, signal.SIGTERM):
            self.previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc_info) -> None:
        for signum, handler in self.previous.items():
            signal.signal(signum, handler)

    def _handle(self, signum, frame) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def requested(self) -> bool:
        return self.signum is not None


class ProgressLine:
    """A short progress line on ``stream``: rewritten in place on a terminal (``\\r``),
    one plain line per chunk otherwise."""

    def __init__(self, stream: IO[str] | None = None):
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.open = False

    def update(self, prefix: str, run: Run) -> None:
        p = run.progress()
        per_point = p.steps_per_s / max(run.num_points, 1)
        remaining = max(p.total_steps - p.steps, 0) / max(per_point, 1e-9)
        episodes = run.spec.episodes
        text = (
            f"{prefix}step {p.steps}/{p.total_steps} | episodes {p.episodes_min}"
            f"{f'/{episodes}' if episodes else ''} | return {p.recent_return:.1f} | "
            f"{p.steps_per_s:.0f} steps/s | ETA {'<=' if episodes else ''}"
            f"{_duration(remaining)}"
        )
        if self.tty:
            self.stream.write("\r" + text + "\x1b[K")
            self.open = True
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def message(self, text: str) -> None:
        self.end()
        self.stream.write(text + "\n")
        self.stream.flush()

    def end(self) -> None:
        if self.open:
            self.stream.write("\n")
            self.stream.flush()
            self.open = False


class Checkpoints(Callbacks):
    """The command line's hooks of :meth:`Run.run`: a checkpoint at every safe point
    (the last without the replay buffer, unless ``keep_buffer``), progress, stops.

    With several processes each saves its own points at every safe point but the
    last (:mod:`experiments.command.folder`); the last gathers the agents into the plain
    checkpoint, which process 0 writes.
    """

    def __init__(self, plan: Plan, index: int, progress: ProgressLine, stop):
        self.plan, self.index = plan, index
        self.process, self.processes = jax.process_index(), jax.process_count()
        self.path = folder.checkpoint_path(plan.out, index, len(plan.runs))
        self.progress_line, self.stop = progress, stop
        self.prefix = f"{plan.runs[index].label}: "
        if len(plan.runs) > 1:
            self.prefix = f"[{index + 1}/{len(plan.runs)}] {self.prefix}"
        self.last_saved: tuple[Path, int] | None = None

    def save(self, run: Run) -> None:
        if self.processes > 1:
            self._save_shard(run)
            return
        keep = self.plan.options.keep_buffer or not run.complete
        snapshot = run.snapshot(keep_buffer=keep)
        folder.save_checkpoint(self.path, snapshot, self.plan.runs[self.index])
        self.last_saved = (self.path, run.steps_done)

    def own_shards(self) -> dict[int, Path]:
        return folder.own_shards(
            self.plan.out, self.index, len(self.plan.runs), self.process, self.processes
        )

    def _save_shard(self, run: Run) -> None:
        run_plan, step = self.plan.runs[self.index], run.steps_done
        if run.complete:
            snapshot = run.snapshot(keep_buffer=False, gather=True)  # every process
            if distributed.is_lead():
                folder.save_checkpoint(self.path, snapshot, run_plan)
            path, keep = self.path, set()
        else:
            path = folder.shard_path(
                self.plan.out,
                self.index,
                len(self.plan.runs),
                self.process,
                self.processes,
                step,
            )
            folder.save_checkpoint(path, run.snapshot(), run_plan)
            keep = {step}
        # Older files go only once every process holds this step (folder's rule).
        distributed.barrier(f"checkpoint run {self.index} step {step} {run.complete}")
        for old_step, old in self.own_shards().items():
            if old_step not in keep:
                old.unlink(missing_ok=True)
        self.last_saved = (path, step)

    def progress(self, run: Run) -> None:
        self.progress_line.update(self.prefix, run)

    def stop_requested(self) -> bool:
        return self.stop.requested()


def train(hooks: Checkpoints, resumable: bool) -> report.RunResult:
    """The hooks' run of the plan, from its checkpoint if ``resumable``."""
    run_plan, message = hooks.plan.runs[hooks.index], hooks.progress_line.message
    run = Run(run_plan.spec)
    path = folder.resume_checkpoint(
        hooks.plan.out,
        hooks.index,
        len(hooks.plan.runs),
        resumable,
        hooks.process,
        hooks.processes,
    )
    if path is not None:
        try:
            run.restore(folder.load_checkpoint(path)[0])
        except ValueError as error:
            raise UsageError(
                f"checkpoint {path} does not fit this run ({error}); pass "
                "resume=false to start over"
            ) from None
        hooks.last_saved = (path, run.steps_done)
        message(f"{hooks.prefix}resuming at step {run.steps_done} ({path.name})")
    else:
        devices = jax.devices()
        processes = (
            f" of {jax.process_count()} processes" if jax.process_count() > 1 else ""
        )
        message(
            f"{hooks.prefix}{run.num_points} points ({len(run_plan.hparams)} x "
            f"{run_plan.spec.seeds} seeds) on {len(devices)} {devices[0].platform} "
            f"device(s){processes}; compiling and warming up"
        )
    try:
        metrics = run.run(hooks)
    except NonFiniteLoss as error:
        raise NonFiniteLoss(
            f"{error} of {run_plan.label}; checkpoint saved in {hooks.path}"
        ) from None
    hooks.progress_line.end()
    result = report.RunResult(
        metrics=report.with_refit_failures(metrics),
        steps=run.steps_done,
        compile_s=run.compile_s,
        run_s=run.run_s,
        steps_per_s=run.progress().steps_per_s,
    )
    message(
        f"{hooks.prefix}done, {result.steps} steps, {result.steps_per_s:.0f} steps/s, "
        f"compile {result.compile_s:.1f} s"
    )
    return result


EXIT_FINISHED = -1  # process 0 found the run finished: every process exits 0


def main(argv: Sequence[str] | None = None) -> int:
    """parse -> plan -> folder -> train -> report -> write; the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        plan = checked_plan(argv)
    except HelpRequested:
        print(help_text())
        return 0
    except ValueError as error:
        return _fail(error, EXIT_USAGE)
    command = shlex.join(["python", "-m", "experiments.run", *argv])
    state, lock, code = open_folder(plan, command)
    try:
        code = distributed.from_lead(code)
        if code:
            return max(code, 0)
        shared = not distributed.any_process(not (plan.out / folder.CONFIG).exists())
    except distributed.PeerLost as error:
        return _fail(error, EXIT_PEER_LOST)
    if not shared:
        with lock:
            return _fail(
                ValueError(
                    f"out {str(plan.out)!r} is not the same folder on every process: "
                    "several processes need out on a filesystem they all share"
                ),
                EXIT_USAGE,
            )
    resumable = state.resumable if state is not None else (False,) * len(plan.runs)
    return train_and_write(plan, resumable, lock, command)


def checked_plan(argv: Sequence[str]) -> Plan:
    """The plan of ``argv``, checked against jax.distributed and the memory."""
    plan = parse_plan(argv)
    if plan.processes.requested and not jax.distributed.is_initialized():
        raise ValueError(
            "coordinator, num_processes, process_id and distributed work only "
            "with python -m experiments.run (jax.distributed starts before "
            "anything else)"
        )
    for run_plan in plan.runs:
        resources.check_memory(run_plan.spec)
    return plan


def open_folder(plan: Plan, command: str) -> tuple[folder.FolderState | None, IO, int]:
    """Process 0 reads ``out`` and, unless it holds this finished run (then printed,
    code ``EXIT_FINISHED``) or cannot be used (code 2), locks and prepares it: the
    folder's state, the lock and the code every process goes on with."""
    lock, state, code = contextlib.nullcontext(), None, 0
    if distributed.is_lead():
        try:
            state = folder.inspect(plan, jax.process_count())
            if state.finished_summary is not None:
                print(f"{plan.out} holds this finished run (overwrite=true reruns it):")
                print(report.format_table(state.finished_summary))
                code = EXIT_FINISHED
            else:
                lock = folder.prepare(plan, state, shlex.split(command))
        except ValueError as error:
            code = _fail(error, EXIT_USAGE)
    return state, lock, code


def train_and_write(plan: Plan, resumable, lock, command: str) -> int:
    """Trains every run of the plan, then process 0 summarises them and writes the
    results into ``out``; the exit code (an interrupted run keeps its checkpoint)."""
    progress = ProgressLine(None if distributed.is_lead() else open(os.devnull, "w"))
    hooks = None
    with lock, StopRequests() as stop:
        try:
            progress.message(f"output: {plan.out}")
            results = []
            for i in range(len(plan.runs)):
                hooks = Checkpoints(plan, i, progress, stop)
                results.append(train(hooks, resumable[i]))
            if distributed.is_lead():
                summary = report.summarize(plan, results)
                arrays = report.metrics_arrays(plan.runs, results)
                curves = plots.plot_curves(plan.runs, results, title=plan.env_id)
                folder.write_results(plan.out, arrays, curves, summary)
        except UsageError as error:
            return _fail(error, EXIT_USAGE)
        except NonFiniteLoss as error:
            return _fail(error, EXIT_NONFINITE)
        except distributed.PeerLost as error:
            return _fail(
                distributed.PeerLost(
                    f"{error}; the checkpoints are kept: rerun every process with "
                    "the same command to resume"
                ),
                EXIT_PEER_LOST,
            )
        except (Interrupted, KeyboardInterrupt):
            progress.end()
            return _interrupted(hooks, stop, command)
        except OSError as error:
            return _fail(error, 1)
        finally:
            progress.end()
    if not distributed.is_lead():
        return 0
    print(f"results in {plan.out}:")
    print(report.format_table(summary))
    return 0


def _interrupted(hooks: Checkpoints | None, stop: StopRequests, command: str) -> int:
    """Says where the last checkpoint is and how to resume; 128 + the signal."""
    if hooks is None or hooks.last_saved is None:
        text = f"interrupted before the first checkpoint; to start: {command}"
    else:
        path, step = hooks.last_saved
        text = (
            f"interrupted, checkpoint of step {step} saved in {path}; to "
            f"resume, run the same command: {command}"
        )
    if distributed.is_lead() or stop.signum is not None:
        print(text, file=sys.stderr)
    return 128 + (stop.signum or signal.SIGINT)


def _fail(error: BaseException, code: int) -> int:
    lines = str(error).strip().splitlines() or [type(error).__name__]
    print(f"error: {lines[0]}", file=sys.stderr)
    return code


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds}s"
    if seconds < 3600:
        return f"{seconds // 60}m{seconds % 60:02d}s"
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m"

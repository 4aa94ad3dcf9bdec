"""Train agents from the command line: ``python -m experiments.run key=value ...``.

``--help`` lists every key. The runs checkpoint after the warm-up and after every chunk;
rerunning the same command resumes an interrupted run, and prints the summary of a
finished one. Exit codes: 0 done, 2 bad input, 3 non-finite loss, 130 interrupted
(128 + the signal for SIGTERM).
"""

from __future__ import annotations

import os

# Before anything imports jax: each CPU core a device, so that Run shards the point axis
# over them (harmless on GPU). A user's own XLA_FLAGS is left alone. Only when run as a
# program, so that importing this module (tests) does not change the environment.
if __name__ == "__main__" and "XLA_FLAGS" not in os.environ:
    os.environ["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={os.cpu_count()}"

import shlex  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from experiments import cli, outputs  # noqa: E402

EXIT_USAGE = 2
EXIT_NONFINITE = 3
EXIT_INTERRUPTED = 130


class Interrupted(Exception):
    """A stop was requested (Ctrl-C or SIGTERM) and the checkpoint is saved."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


class UsageError(ValueError):
    """Input found bad only once training started (a checkpoint that does not fit)."""


class NonFiniteLoss(Exception):
    """Some point's loss is not finite; the message says where."""


class StopRequests:
    """SIGINT and SIGTERM set a flag, read between chunks, where a checkpoint is safe.

    A compiled chunk cannot be interrupted anyway, and stopping halfway through the
    host's bookkeeping would leave a donated, deleted state behind. A second signal
    raises ``KeyboardInterrupt`` at once; the last checkpoint is kept.
    """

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
        sys.stderr.write(
            "\nstopping after this chunk to save a checkpoint (Ctrl-C again: stop now, "
            "keeping the last checkpoint)\n"
        )
        sys.stderr.flush()

    def check(self) -> None:
        if self.signum is not None:
            raise Interrupted(self.signum)


class Trainer:
    """Drives each run of a plan through its chunks, checkpointing after each."""

    def __init__(
        self, plan: cli.Plan, progress: outputs.ProgressLine, stop: StopRequests
    ):
        self.plan = plan
        self.progress = progress
        self.stop = stop
        self.last_saved: tuple[Path, int] | None = None

    def train(self, index: int, resumable: bool) -> outputs.RunResult:
        import jax

        from ipblr_jax.runner import Run

        run_plan = self.plan.runs[index]
        num_runs = len(self.plan.runs)
        path = outputs.checkpoint_path(self.plan.out, index, num_runs)
        prefix = f"{run_plan.label}: "
        if num_runs > 1:
            prefix = f"[{index + 1}/{num_runs}] {prefix}"
        run = Run(run_plan.spec)
        if resumable:
            try:
                run.restore(outputs.load_checkpoint(path))
            except ValueError as error:
                raise UsageError(
                    f"checkpoint {path} does not fit this run ({error}); pass "
                    "resume=false to start over"
                ) from None
            align_chunks(run)
            self.progress.message(
                f"{prefix}resuming at step {run.steps_done} ({path.name})"
            )
        else:
            devices = jax.local_devices()
            self.progress.message(
                f"{prefix}{run.num_points} points ({len(run_plan.hparams)} x "
                f"{run_plan.spec.seeds} seeds) on {len(devices)} {devices[0].platform} "
                f"device(s); compiling and warming up"
            )
            run.start()
            self.save(run, path, run_plan)
            self.stop.check()
        while not run.finished:
            run.run_chunk()
            self.save(run, path, run_plan)
            problem = nonfinite_loss(run, run_plan)
            if problem:
                raise NonFiniteLoss(f"{problem}; checkpoint saved in {path}")
            self.progress.update(prefix, run)
            self.stop.check()
        if run.finish():
            self.save(run, path, run_plan)
        self.progress.end()
        result = outputs.RunResult(
            metrics=run.metrics(),
            steps=run.steps_done,
            compile_s=run.compile_s,
            run_s=run.run_s,
            steps_per_s=run.progress().steps_per_s,
        )
        self.progress.message(
            f"{prefix}done, {result.steps} steps, {result.steps_per_s:.0f} steps/s, "
            f"compile {result.compile_s:.1f} s"
        )
        return result

    def save(self, run, path: Path, run_plan: cli.RunPlan) -> None:
        outputs.save_checkpoint(path, run.snapshot(), run_plan)
        self.last_saved = (path, run.steps_done)


def align_chunks(run) -> None:
    """Count the restored chunks in this spec's chunk size.

    The same unless the budget changed on resume: ``steps`` sets the chunk size, and
    ``Run.finished`` counts chunks.
    """
    static = run.spec.static
    blocks_done = (run.steps_done - static.warmup) // static.blr_every
    run.chunks_done = blocks_done // run.spec.blocks_per_chunk


def nonfinite_loss(run, run_plan: cli.RunPlan) -> str | None:
    """Where the last chunk's loss first is NaN or inf, or ``None``."""
    loss = np.asarray(run.host.loss[-1])[: run.num_points]  # [P, B]
    bad = np.argwhere(~np.isfinite(loss))
    if not bad.size:
        return None
    point, block = (int(v) for v in bad[0])
    h, s = divmod(point, run_plan.spec.seeds)
    step = run.host.block_step[-loss.shape[1] :][block]
    hparams = " ".join(f"{k}={v:g}" for k, v in run_plan.hparams[h]._asdict().items())
    return (
        f"non-finite loss at env steps {step}-{step + run_plan.static.blr_every} of "
        f"{run_plan.label}: seed index {s} (base seed {run_plan.spec.seed}), "
        f"hyperparameter point {h} ({hparams})"
    )


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        plan = cli.parse_plan(argv)
        state = outputs.inspect(plan)
    except cli.HelpRequested:
        print(cli.help_text())
        return 0
    except ValueError as error:
        return _fail(error, EXIT_USAGE)
    if state.finished_summary is not None:
        print(f"{plan.out} holds this finished run (overwrite=true reruns it):")
        print(outputs.format_table(state.finished_summary))
        return 0
    command = shlex.join(["python", "-m", "experiments.run", *argv])
    progress = outputs.ProgressLine()
    try:
        lock = outputs.prepare(plan, state, shlex.split(command))
    except ValueError as error:
        return _fail(error, EXIT_USAGE)
    with lock, StopRequests() as stop:
        trainer = Trainer(plan, progress, stop)
        try:
            progress.message(f"output: {plan.out}")
            results = [
                trainer.train(i, state.resumable[i]) for i in range(len(plan.runs))
            ]
            summary = outputs.write_results(plan, results)
        except UsageError as error:
            progress.end()
            return _fail(error, EXIT_USAGE)
        except NonFiniteLoss as error:
            progress.end()
            return _fail(error, EXIT_NONFINITE)
        except (Interrupted, KeyboardInterrupt) as error:
            progress.end()
            signum = getattr(error, "signum", signal.SIGINT)
            if trainer.last_saved is None:
                text = f"interrupted before the first checkpoint; to start: {command}"
            else:
                path, step = trainer.last_saved
                text = (
                    f"interrupted, checkpoint of step {step} saved in {path}; to "
                    f"resume, run the same command: {command}"
                )
            print(text, file=sys.stderr)
            return 128 + signum
        except OSError as error:
            progress.end()
            return _fail(error, 1)
    print(f"results in {plan.out}:")
    print(outputs.format_table(summary))
    return 0


def _fail(error: BaseException, code: int) -> int:
    lines = str(error).strip().splitlines() or [type(error).__name__]
    print(f"error: {lines[0]}", file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())

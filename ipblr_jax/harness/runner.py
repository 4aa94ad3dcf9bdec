"""The host loop over chunks: sharding, budgets, evaluation, metrics, checkpoints.

Everything per step happens on device inside :mod:`ipblr_jax.train`; this loop only
moves whole chunks' metrics to the host, which gives progress reports, early stopping on
an episode budget and checkpoints at no cost inside the scan. :meth:`Run.run` is the one
host loop: the command line, the benchmark and the tests all drive it, the command line
through :class:`Callbacks`.
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from ipblr_jax.config import HParams, StaticConfig
from ipblr_jax.harness import distributed, snapshot
from ipblr_jax.harness.history import SHARED, History
from ipblr_jax.harness.program import Program, build_program, point_sharding
from ipblr_jax.train import TrainState, block_steps_for, num_blocks

EVAL_KEY_OFFSET = 1_000_003  # eval keys never collide with a training seed's key
POLL_S = 0.02  # how often a stop request is looked at while a compiled call runs
NONFINITE = ("stop", "record")  # RunSpec.nonfinite


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One compiled sweep: ``H`` hyperparameter points times ``seeds`` seeds.

    Attributes:
        static: the compiled-in config.
        hparams: the H hyperparameter points (plain floats).
        seeds: seeds per hyperparameter point; seed i uses
            fold_in(key(seed), first_seed + i) at every point.
        seed: base seed.
        first_seed: index of the first seed, so that a run with first_seed=K adds
            seeds K, K+1, ... to a K-seed run of the same base seed.
        steps: env-step budget per seed, warm-up included, at least the warm-up
            (rounded up to whole chunks of blocks; a budget that ends before one whole
            block past the warm-up runs one short block); null: episodes *
            max_steps_in_episode.
        episodes: stop once every seed has finished this many episodes (0: no limit;
            the command line makes it 0 when only steps is given).
        solve_return: stop (at a chunk end) once every seed has solved: the fraction
            of its episodes so far with a return below solve_return fell under 0.9
            (bsuite's deep_sea learning time; DeepSea: 0.5, the treasure); on
            stochastic DeepSea, whose returns are noisy, the bad episodes are
            bsuite's flag instead (a "left" on the diagonal), and solve_return only
            turns the stop on; null: never stop early.
        solve_tests: with solve_return, the stop also waits until every seed has
            passed this many greedy evaluations in a row, each's mean return at least
            solve_return (the solve test of Successor Uncertainties' authors on
            DeepSea: 10 greedy episodes in a row, one every 10 training episodes);
            0: bsuite's rule alone.
        eval_every: greedy evaluation every this many env steps (at chunk ends).
        chunk_blocks: BLR blocks per jitted chunk, at most (a checkpoint each).
        nonfinite: what a point's non-finite TD loss does: stop (the run stops after
            that chunk's checkpoint) or record (the point runs on, its network NaN:
            its greedy action is then argmax of NaN, action 0; the summary gives each
            seed's first such block as diverged_step). The other points are never
            touched.
    """

    static: StaticConfig
    hparams: tuple[HParams, ...]
    seeds: int = 5
    seed: int = 0
    first_seed: int = 0
    steps: int | None = None
    episodes: int = 1000
    solve_return: float | None = None
    solve_tests: int = 0
    eval_every: int = 10_000
    chunk_blocks: int = 5
    nonfinite: str = "stop"

    def __post_init__(self) -> None:
        if self.steps is None:
            steps = self.episodes * self.static.max_steps_in_episode
            object.__setattr__(self, "steps", steps)
        for name, low in (
            ("seeds", 1),
            ("seed", 0),
            ("first_seed", 0),
            ("episodes", 0),
            ("solve_tests", 0),
            ("eval_every", 1),
            ("chunk_blocks", 1),
        ):
            if getattr(self, name) < low:
                raise ValueError(
                    f"{name} must be an integer >= {low}, got {getattr(self, name)}"
                )
        if self.steps < self.static.warmup:
            raise ValueError(
                f"steps must be >= the warm-up of {self.static.warmup} steps, got "
                f"{self.steps}"
            )
        if self.nonfinite not in NONFINITE:
            raise ValueError(
                f"nonfinite must be one of {', '.join(NONFINITE)}, "
                f"got {self.nonfinite!r}"
            )
        if self.solve_return is not None and not math.isfinite(self.solve_return):
            raise ValueError(f"solve_return must be finite, got {self.solve_return}")
        if self.solve_tests and self.solve_return is None:
            raise ValueError(
                "solve_tests needs solve_return (the return that a greedy test must "
                "reach)"
            )
        for hp in self.hparams:
            hp.validate()

    @property
    def block_steps(self) -> int:
        """Env steps of a block: the agent's, or the short block of a budget that
        ends before one whole block (:func:`ipblr_jax.train.block_steps_for`)."""
        return block_steps_for(self.static, self.steps)

    @property
    def num_blocks(self) -> int:
        return num_blocks(self.static, self.steps)

    @property
    def blocks_per_chunk(self) -> int:
        # As even as possible, so that the last chunk has the same shape (one compile).
        if not self.num_blocks:
            return 1  # the warm-up alone: no chunk runs
        chunks = math.ceil(self.num_blocks / min(self.chunk_blocks, self.num_blocks))
        return math.ceil(self.num_blocks / chunks)

    @property
    def num_chunks(self) -> int:
        return math.ceil(self.num_blocks / self.blocks_per_chunk)

    @property
    def total_steps(self) -> int:
        blocks = self.num_chunks * self.blocks_per_chunk
        return self.static.warmup + blocks * self.block_steps

    @property
    def num_points(self) -> int:
        return len(self.hparams) * self.seeds


@dataclasses.dataclass
class Progress:
    """What the host knows after a chunk."""

    steps: int
    total_steps: int
    episodes_min: int
    recent_return: float
    steps_per_s: float  # summed over points, compile excluded


class Interrupted(Exception):
    """A stop was requested; the in-flight call was abandoned (its state is gone)."""


class NonFiniteLoss(Exception):
    """A point's TD loss is not finite; the message says where."""


class Callbacks:
    """Hooks of :meth:`Run.run`; this base does nothing and never asks to stop."""

    def save(self, run: Run) -> None:
        """After the warm-up, every chunk and the final evaluation: a safe point."""

    def progress(self, run: Run) -> None:
        """After every chunk."""

    def stop_requested(self) -> bool:
        """Polled between chunks and while a compiled call runs."""
        return False


# (static, blocks, block steps, name, points, devices) -> executable
_COMPILED: dict[tuple, object] = {}


class Run:
    """A sweep's device state and host-side history.

    :meth:`run` drives it to the end.
    """

    def __init__(self, spec: RunSpec):
        self.spec = spec
        self.num_points = spec.num_points
        self.sharding, self.padded = point_sharding(self.num_points)
        self.program: Program = build_program(
            spec.static, spec.blocks_per_chunk, self.sharding.mesh, spec.block_steps
        )
        self.compile_s = 0.0
        self.run_s = 0.0
        self.chunks_done = 0
        self.steps_done = 0
        self.state: TrainState | None = None
        self.complete = False  # finished and evaluated: only the agents still matter
        self.history = History(self.padded)
        self._stop_requested = Callbacks().stop_requested

    def point_hparams(self) -> HParams:
        """``[P_padded]`` stacked hyperparameters; point ``p = h * seeds + s``."""
        rows = [hp for hp in self.spec.hparams for _ in range(self.spec.seeds)]
        rows += [rows[0]] * (self.padded - len(rows))
        stacked = jax.tree.map(lambda *col: np.asarray(col, np.float32), *rows)
        return jax.tree.map(
            lambda col: distributed.global_array(col, self.sharding), stacked
        )

    def point_keys(self) -> jax.Array:
        base = jax.random.key(self.spec.seed)
        seed_index = np.arange(self.padded) % self.spec.seeds + self.spec.first_seed
        seed_index[self.num_points :] = self.spec.first_seed
        keys = jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.asarray(seed_index))
        return self._global_keys(keys)

    def _global_keys(self, keys: jax.Array) -> jax.Array:
        """Typed keys ``[P_padded]`` computed on this host, sharded over the points."""
        data = np.asarray(jax.random.key_data(keys))
        # The default key implementation, as jax.random.key makes every key here.
        return jax.random.wrap_key_data(distributed.global_array(data, self.sharding))

    def _call(self, name: str, *args):
        # Compiled ahead of time, so that compile time is measured apart from run time,
        # and cached per program and input shapes: a new run of the same static config
        # and size (new hyperparameter values, new seeds) reuses the executable.
        cache_key = (
            self.spec.static,
            self.spec.blocks_per_chunk,
            self.spec.block_steps,
            name,
            self.padded,
            self.sharding.mesh.size,
        )
        if cache_key not in _COMPILED:
            start = time.perf_counter()
            _COMPILED[cache_key] = getattr(self.program, name).lower(*args).compile()
            self.compile_s += time.perf_counter() - start
        start = time.perf_counter()
        out = _COMPILED[cache_key](*args)
        # Dispatch is asynchronous: wait here in short sleeps rather than inside a
        # blocking call, so that signal handlers run and a stop is honoured at once.
        leaves = [x for x in jax.tree.leaves(out) if hasattr(x, "is_ready")]
        delay = 0.001  # doubling up to POLL_S: short calls are not rounded up to it
        # With several processes a call is never abandoned: a stop waits for the
        # chunk's end, where every process agrees on it (``_saved``).
        alone = jax.process_count() == 1
        while not all(leaf.is_ready() for leaf in leaves):
            if alone and self._stop_requested():
                self.state = None  # donated to the abandoned call
                raise Interrupted
            time.sleep(delay)
            delay = min(2 * delay, POLL_S)
        self.run_s += time.perf_counter() - start
        return out

    def start(self) -> None:
        """Initialise every point and run the warm-up."""
        hp = self.point_hparams()
        self.state = self._call("init", hp, self.point_keys())
        self.state, steps = self._call("warmup", hp, self.state)
        self.steps_done = self.spec.static.warmup
        self.history.add_steps(distributed.to_host(steps), offset=0)

    def run_chunk(self) -> None:
        start_step = self.steps_done
        self.state, blocks = self._call("chunk", self.point_hparams(), self.state)
        blocks = distributed.to_host(blocks)
        self.history.add_blocks(blocks, start_step, self.spec.block_steps)
        self.chunks_done += 1
        self.steps_done += self.spec.blocks_per_chunk * self.spec.block_steps
        if self.steps_done // self.spec.eval_every > start_step // self.spec.eval_every:
            self.evaluate()

    def evaluate(self) -> None:
        base = jax.random.fold_in(
            jax.random.key(self.spec.seed + EVAL_KEY_OFFSET), self.steps_done
        )
        keys = self._global_keys(jax.random.split(base, self.padded))
        returns = self._call("evaluate", self.state.agent, self.state.env_state, keys)
        self.history.add_eval(self.steps_done, np.asarray(distributed.to_host(returns)))

    @property
    def started(self) -> bool:
        return self.steps_done > 0

    @property
    def finished(self) -> bool:
        if self.chunks_done >= self.spec.num_chunks:
            return True
        if not self.chunks_done:
            return False  # a run trains at least one chunk (where its budget has one)
        solve = self.spec.solve_return
        if solve is not None and self.history.all_solved(self.num_points, solve):
            tests = self.spec.solve_tests
            if not tests or self.history.all_tests_passed(
                self.num_points, solve, tests
            ):
                return True  # looked at chunk ends
        if self.spec.episodes:
            counts = self.history.episode_counts()[: self.num_points]
            return bool(np.all(counts >= self.spec.episodes))
        return False

    def progress(self) -> Progress:
        counts = self.history.episode_counts()[: self.num_points]
        return Progress(
            steps=self.steps_done,
            total_steps=self.spec.total_steps,
            episodes_min=int(counts.min()),
            recent_return=self.history.recent_return(self.num_points),
            steps_per_s=self.steps_done * self.num_points / max(self.run_s, 1e-9),
        )

    def run(self, callbacks: Callbacks | None = None) -> dict[str, np.ndarray]:
        """Warm up (unless resumed), run chunks until a budget is met, evaluate at the
        end; returns :meth:`metrics`. ``callbacks.save`` sees every safe point, the
        last one with ``complete`` set.

        Raises:
            Interrupted: when ``callbacks.stop_requested()``; the last ``save`` holds.
            NonFiniteLoss: after the ``save`` of the chunk where a loss is not finite.
        """
        callbacks = callbacks or Callbacks()
        self._stop_requested = callbacks.stop_requested
        if not self.started:
            self.start()
            self._saved(callbacks)
        while not self.finished:
            self.run_chunk()
            self._saved(callbacks)
            self._check_finite()
            callbacks.progress(self)
        if not self.complete:
            self.finish()
            self.complete = True
            callbacks.save(self)
        return self.metrics()

    def _saved(self, callbacks: Callbacks) -> None:
        callbacks.save(self)
        stop = callbacks.stop_requested()
        if jax.process_count() > 1:
            stop = distributed.any_process(stop)  # every process stops here, or none
        if stop:
            raise Interrupted

    def finish(self) -> bool:
        """Evaluates at the final step unless that was just done; True if it ran."""
        if self.history.eval_step and self.history.eval_step[-1] == self.steps_done:
            return False
        self.evaluate()
        return True

    def _check_finite(self) -> None:
        if self.spec.nonfinite == "record":
            return  # the summary reads each point's losses (diverged_step)
        loss, block_steps = self.history.last_losses()
        bad = np.argwhere(~np.isfinite(loss[: self.num_points]))
        if not bad.size:
            return
        point, block = (int(v) for v in bad[0])
        h, s = divmod(point, self.spec.seeds)
        step = block_steps[block]
        hparams = " ".join(f"{k}={v:g}" for k, v in self.spec.hparams[h].flat().items())
        raise NonFiniteLoss(
            "non-finite loss at env steps "
            f"{step}-{step + self.spec.block_steps}: "
            f"seed index {self.spec.first_seed + s} (base seed {self.spec.seed}), "
            f"hyperparameter point {h} "
            f"({hparams})"
        )

    def snapshot(
        self, keep_buffer: bool = True, gather: bool = False
    ) -> dict[str, np.ndarray]:
        """The run as flat, named NumPy arrays: device state, history, counters.

        ``keep_buffer=False`` leaves the replay buffer out (a finished run's agents are
        all that is kept; such a snapshot cannot train further).

        With several processes, each holds its own rows of the device state (the
        entry ``layout``: process, processes, first and end row), or with ``gather``
        (every process must call it then) all rows. One process: all rows.
        """
        out = snapshot.state_arrays(self.state, keep_buffer, gather)
        if jax.process_count() > 1 and not gather:
            out["layout"] = snapshot.layout_row(self.sharding, self.padded)
        out.update(snapshot.history_arrays(self.history))
        out["counters"] = np.array([self.chunks_done, self.steps_done], np.int64)
        out["seconds"] = np.array([self.compile_s, self.run_s], np.float64)
        return out

    def restore(self, data: dict[str, np.ndarray]) -> None:
        """Inverse of :meth:`snapshot`; ``ValueError`` when it does not fit this run.

        The chunk count is realigned to this spec's chunk size, which changes when the
        budget does. A snapshot without its buffer restores a finished run's history
        only.
        """
        head_names = self.program.setup.agent.refit_metrics._fields
        self.history = snapshot.restore_history(data, self.padded, head_names)
        self.compile_s, self.run_s = (float(v) for v in data["seconds"])
        self.steps_done = int(data["counters"][1])
        static = self.spec.static
        trained = self.steps_done - static.warmup
        if trained % self.spec.block_steps:
            raise ValueError(
                f"it trained {trained} steps past the warm-up, not a whole number of "
                f"this budget's blocks of {self.spec.block_steps} steps (a budget "
                "shorter than one block runs one short block: resume it with that "
                "budget)"
            )
        blocks_done = trained // self.spec.block_steps
        self.chunks_done = blocks_done // self.spec.blocks_per_chunk
        if not any(k.startswith(snapshot.BUFFER) for k in data):
            if not self.finished:
                raise ValueError(
                    "it holds a finished run without its replay buffer, which cannot "
                    "train further (keep_buffer=true keeps the buffer)"
                )
            self.complete = True
            return
        template = jax.eval_shape(
            self.program.init, self.point_hparams(), self.point_keys()
        )
        self.state = snapshot.restore_state(template, data, self.sharding, self.padded)

    def metrics(self) -> dict[str, np.ndarray]:
        """Per-point arrays with a leading ``[H, S]``; see the README for the keys."""
        shape = (len(self.spec.hparams), self.spec.seeds)
        out = self.history.arrays(self.num_points, self.spec.episodes)
        return {
            k: (v if k in SHARED else v.reshape(shape + v.shape[1:]))
            for k, v in out.items()
        }

"""The host loop over chunks: sharding, episode budget, evaluation, metrics, timing.

Everything per step happens on device inside :mod:`ipblr_jax.train`; this loop only
moves whole chunks' metrics to the host, which gives progress reports, early stopping on
an episode budget and checkpoints at no cost inside the scan.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ipblr_jax.config import HParams, StaticConfig
from ipblr_jax.train import Program, TrainState, build_program, point_sharding

EVAL_KEY_OFFSET = 1_000_003  # eval keys never collide with a training seed's key

_COMPILED: dict[
    tuple, object
] = {}  # (static, chunk blocks, function, points) -> executable


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One compiled sweep: ``H`` hyperparameter points times ``seeds`` seeds.

    Attributes:
        static: the compiled-in config.
        hparams: the ``H`` hyperparameter points (plain floats).
        seeds: seeds per point; seed ``i`` uses ``fold_in(key(seed), i)`` at every point.
        seed: the base seed.
        steps: env-step budget per point, warm-up included (rounded up to whole blocks).
        episodes: stop once every point has finished this many episodes (0: no limit).
        eval_every: evaluate greedily every this many env steps (at chunk ends).
        chunk_blocks: BLR blocks per jitted chunk (at most).
    """

    static: StaticConfig
    hparams: tuple[HParams, ...]
    seeds: int = 5
    seed: int = 0
    steps: int = 100_000
    episodes: int = 0
    eval_every: int = 10_000
    chunk_blocks: int = 5

    def __post_init__(self) -> None:
        if self.seeds < 1:
            raise ValueError(f"seeds must be >= 1, got {self.seeds}")
        if self.steps < self.static.warmup + self.static.blr_every:
            raise ValueError(
                f"steps must be >= warmup + blr_every = "
                f"{self.static.warmup + self.static.blr_every}, got {self.steps}"
            )
        if self.episodes < 0 or self.eval_every < 1 or self.chunk_blocks < 1:
            raise ValueError("episodes must be >= 0, eval_every and chunk_blocks >= 1")
        for hp in self.hparams:
            hp.validate()

    @property
    def num_blocks(self) -> int:
        return math.ceil((self.steps - self.static.warmup) / self.static.blr_every)

    @property
    def blocks_per_chunk(self) -> int:
        # As even as possible, so that the last chunk has the same shape (one compile).
        chunks = math.ceil(self.num_blocks / min(self.chunk_blocks, self.num_blocks))
        return math.ceil(self.num_blocks / chunks)

    @property
    def num_chunks(self) -> int:
        return math.ceil(self.num_blocks / self.blocks_per_chunk)

    @property
    def total_steps(self) -> int:
        blocks = self.num_chunks * self.blocks_per_chunk
        return self.static.warmup + blocks * self.static.blr_every


@dataclasses.dataclass
class Progress:
    """What the host knows after a chunk (passed to the progress callback)."""

    chunk: int
    num_chunks: int
    steps: int
    total_steps: int
    episodes_min: int
    recent_return: float
    steps_per_s: float
    elapsed_s: float


class Run:
    """A sweep's device state and host-side metrics; ``run()`` drives it to the end."""

    def __init__(self, spec: RunSpec):
        self.spec = spec
        self.num_points = len(spec.hparams) * spec.seeds
        self.sharding, self.padded = point_sharding(self.num_points)
        self.program: Program = build_program(spec.static, spec.blocks_per_chunk)
        self.compile_s = 0.0
        self.run_s = 0.0
        self.chunks_done = 0
        self.steps_done = 0
        self.state: TrainState | None = None
        self.host = _HostMetrics(self.padded)

    # -- points ---------------------------------------------------------------
    def point_hparams(self) -> HParams:
        """``[P_padded]`` stacked hyperparameters; point ``p = h * seeds + s``."""
        rows = [hp for hp in self.spec.hparams for _ in range(self.spec.seeds)]
        rows += [rows[0]] * (self.padded - len(rows))
        stacked = HParams(
            *(np.asarray(col, np.float32) for col in zip(*rows, strict=True))
        )
        return jax.device_put(stacked, self.sharding)

    def point_keys(self) -> jax.Array:
        base = jax.random.key(self.spec.seed)
        seed_index = np.arange(self.padded) % self.spec.seeds
        seed_index[self.num_points :] = 0
        keys = jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.asarray(seed_index))
        return jax.device_put(keys, self.sharding)

    # -- compiled calls (compile time measured apart from run time) ------------
    def _call(self, name: str, *args):
        # Compiled ahead of time, so that compile time is measured apart from run time,
        # and cached per program and input shapes: a new run of the same static config
        # and size (new hyperparameter values, new seeds) reuses the executable.
        cache_key = (self.spec.static, self.spec.blocks_per_chunk, name, self.padded)
        if cache_key not in _COMPILED:
            start = time.perf_counter()
            _COMPILED[cache_key] = getattr(self.program, name).lower(*args).compile()
            self.compile_s += time.perf_counter() - start
        start = time.perf_counter()
        out = _COMPILED[cache_key](*args)
        jax.block_until_ready(out)
        self.run_s += time.perf_counter() - start
        return out

    def start(self) -> None:
        hp = self.point_hparams()
        self.state = self._call("init", hp, self.point_keys())
        self.state, steps = self._call("warmup", hp, self.state)
        self.steps_done = self.spec.static.warmup
        self.host.add_steps(jax.device_get(steps), offset=0)

    def run_chunk(self) -> None:
        hp = self.point_hparams()
        start_step = self.steps_done
        self.state, blocks = self._call("chunk", hp, self.state)
        blocks = jax.device_get(blocks)
        self.host.add_blocks(blocks, start_step, self.spec.static.blr_every)
        self.chunks_done += 1
        self.steps_done += self.spec.blocks_per_chunk * self.spec.static.blr_every
        if self.steps_done // self.spec.eval_every > start_step // self.spec.eval_every:
            self.evaluate()

    def evaluate(self) -> None:
        base = jax.random.fold_in(
            jax.random.key(self.spec.seed + EVAL_KEY_OFFSET), self.steps_done
        )
        keys = jax.device_put(jax.random.split(base, self.padded), self.sharding)
        returns = self._call("evaluate", self.state, keys)
        self.host.add_eval(self.steps_done, np.asarray(jax.device_get(returns)))

    @property
    def finished(self) -> bool:
        if self.chunks_done >= self.spec.num_chunks:
            return True
        if self.spec.episodes:
            counts = self.host.episode_counts()[: self.num_points]
            return bool(np.all(counts >= self.spec.episodes))
        return False

    def progress(self) -> Progress:
        counts = self.host.episode_counts()[: self.num_points]
        return Progress(
            chunk=self.chunks_done,
            num_chunks=self.spec.num_chunks,
            steps=self.steps_done,
            total_steps=self.spec.total_steps,
            episodes_min=int(counts.min()),
            recent_return=self.host.recent_return(self.num_points),
            steps_per_s=self.steps_done * self.num_points / max(self.run_s, 1e-9),
            elapsed_s=self.run_s + self.compile_s,
        )

    def run(
        self, on_chunk: Callable[[Run], None] | None = None
    ) -> dict[str, np.ndarray]:
        if self.state is None:
            self.start()
        while not self.finished:
            self.run_chunk()
            if on_chunk is not None:
                on_chunk(self)
        self.finish()
        return self.metrics()

    def finish(self) -> bool:
        """Evaluates at the final step unless that was just done; True if it ran."""
        if self.host.eval_step and self.host.eval_step[-1] == self.steps_done:
            return False
        self.evaluate()
        return True

    # -- checkpoints ----------------------------------------------------------
    def snapshot(self) -> dict[str, np.ndarray]:
        """The whole run as flat NumPy arrays: device state, host metrics, counters."""
        leaves = jax.tree.leaves(_unwrap_keys(jax.device_get(self.state)))
        out = {f"state/{i:04d}": np.asarray(leaf) for i, leaf in enumerate(leaves)}
        out.update({f"host/{k}": v for k, v in self.host.snapshot().items()})
        out["counters"] = np.array([self.chunks_done, self.steps_done], np.int64)
        out["seconds"] = np.array([self.compile_s, self.run_s], np.float64)
        return out

    def restore(self, data: dict[str, np.ndarray]) -> None:
        """Inverse of :meth:`snapshot`; ``ValueError`` when the shapes do not match."""
        template = jax.eval_shape(
            self.program.init, self.point_hparams(), self.point_keys()
        )
        template = _unwrap_keys(template)
        leaves, treedef = jax.tree.flatten(template)
        saved = sorted(k for k in data if k.startswith("state/"))
        if len(saved) != len(leaves):
            raise ValueError(
                f"checkpoint holds {len(saved)} state arrays, expected {len(leaves)}"
            )
        restored = []
        for name, leaf in zip(saved, leaves, strict=True):
            value = np.asarray(data[name])
            if value.shape != leaf.shape or value.dtype != leaf.dtype:
                raise ValueError(
                    f"checkpoint array {name} is {value.dtype}{list(value.shape)}, "
                    f"expected {leaf.dtype}{list(leaf.shape)}"
                )
            restored.append(value)
        state = _wrap_keys(jax.tree.unflatten(treedef, restored))
        self.state = jax.device_put(state, self.sharding)
        self.host = _HostMetrics.from_snapshot(
            self.padded, {k[5:]: v for k, v in data.items() if k.startswith("host/")}
        )
        self.chunks_done, self.steps_done = (int(v) for v in data["counters"])
        self.compile_s, self.run_s = (float(v) for v in data["seconds"])

    def metrics(self) -> dict[str, np.ndarray]:
        """Per-point arrays with a leading ``[H, S]``; see the README for the keys."""
        shape = (len(self.spec.hparams), self.spec.seeds)
        out = self.host.arrays(self.num_points, self.spec.episodes)
        out = {
            k: (v.reshape(shape + v.shape[1:]) if k not in _SHARED else v)
            for k, v in out.items()
        }
        failures = np.asarray(jax.device_get(self.state.blr_failures))[
            : self.num_points
        ]
        out["blr_failures"] = failures.reshape(shape)
        return out


_SHARED = ("block_step", "eval_step")


def _is_key(x) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


class _KeyData:
    """A typed key's raw data, tagged so that :func:`_wrap_keys` can rebuild it."""

    def __init__(self, data):
        self.data = data


jax.tree_util.register_pytree_node(
    _KeyData, lambda k: ((k.data,), None), lambda _, children: _KeyData(children[0])
)


def _unwrap_keys(tree):
    def unwrap(x):
        if not _is_key(x):
            return x
        if isinstance(x, jax.ShapeDtypeStruct):
            return _KeyData(jax.eval_shape(jax.random.key_data, x))
        return _KeyData(np.asarray(jax.random.key_data(x)))

    return jax.tree.map(unwrap, tree, is_leaf=_is_key)


def _wrap_keys(tree):
    return jax.tree.map(
        lambda x: jax.random.wrap_key_data(x.data) if isinstance(x, _KeyData) else x,
        tree,
        is_leaf=lambda x: isinstance(x, _KeyData),
    )


class _HostMetrics:
    """Chunks' metrics gathered on the host, as plain NumPy (easy to checkpoint)."""

    def __init__(self, padded: int):
        self.padded = padded
        self.episodes: list[list[tuple[int, float, int]]] = [[] for _ in range(padded)]
        self.block_step: list[int] = []
        self.head: dict[str, list[np.ndarray]] = {}
        self.loss: list[np.ndarray] = []
        self.eval_step: list[int] = []
        self.eval_return: list[np.ndarray] = []

    def snapshot(self) -> dict[str, np.ndarray]:
        flat = [
            row for p, eps in enumerate(self.episodes) for row in ((p, *e) for e in eps)
        ]
        episodes = np.asarray(flat, np.float64).reshape(-1, 4)
        out = {
            "episodes": episodes,
            "block_step": np.asarray(self.block_step, np.int64),
            "eval_step": np.asarray(self.eval_step, np.int64),
            "loss": _cat(self.loss, self.padded),
            "eval_return": (
                np.stack(self.eval_return, axis=1)
                if self.eval_return
                else np.zeros((self.padded, 0), np.float32)
            ),
        }
        out.update({f"head/{k}": _cat(v, self.padded) for k, v in self.head.items()})
        return out

    @classmethod
    def from_snapshot(cls, padded: int, data: dict[str, np.ndarray]) -> _HostMetrics:
        host = cls(padded)
        for p, end, ret, length in data["episodes"]:
            host.episodes[int(p)].append((int(end), float(ret), int(length)))
        host.block_step = [int(v) for v in data["block_step"]]
        host.eval_step = [int(v) for v in data["eval_step"]]
        host.loss = [data["loss"]] if data["loss"].shape[1] else []
        host.eval_return = list(np.moveaxis(data["eval_return"], 1, 0))
        host.head = {
            k[5:]: [v] for k, v in data.items() if k.startswith("head/") and v.shape[1]
        }
        return host

    def add_steps(self, steps, offset: int) -> None:
        """``steps``: StepMetrics with ``[P, K]`` fields, K steps from ``offset``."""
        done = np.asarray(steps.done)
        for p, k in zip(*np.nonzero(done), strict=True):
            self.episodes[p].append(
                (
                    offset + int(k) + 1,
                    float(steps.episode_return[p, k]),
                    int(steps.episode_length[p, k]),
                )
            )

    def add_blocks(self, blocks, start_step: int, block_len: int) -> None:
        num_blocks = blocks.loss.shape[1]
        for b in range(num_blocks):
            offset = start_step + b * block_len
            self.block_step.append(offset)
            block = jax.tree.map(lambda x, b=b: x[:, b], blocks.steps)
            self.add_steps(block, offset)
        for name, value in blocks.head._asdict().items():
            self.head.setdefault(name, []).append(np.asarray(value))
        self.loss.append(np.asarray(blocks.loss))

    def add_eval(self, step: int, returns: np.ndarray) -> None:
        self.eval_step.append(step)
        self.eval_return.append(returns.mean(axis=-1))

    def episode_counts(self) -> np.ndarray:
        return np.array([len(e) for e in self.episodes])

    def recent_return(self, num_points: int, window: int = 20) -> float:
        recent = [r for e in self.episodes[:num_points] for _, r, _ in e[-window:]]
        return float(np.mean(recent)) if recent else float("nan")

    def arrays(self, num_points: int, episode_limit: int) -> dict[str, np.ndarray]:
        episodes = [e[:episode_limit] if episode_limit else e for e in self.episodes]
        episodes = episodes[:num_points]
        longest = max((len(e) for e in episodes), default=0)
        ep_return = np.full((num_points, longest), np.nan, np.float32)
        ep_length = np.zeros((num_points, longest), np.int32)
        ep_end = np.zeros((num_points, longest), np.int64)
        for p, eps in enumerate(episodes):
            for i, (end, ret, length) in enumerate(eps):
                ep_end[p, i], ep_return[p, i], ep_length[p, i] = end, ret, length
        out = {
            "episode_return": ep_return,
            "episode_length": ep_length,
            "episode_end_step": ep_end,
            "episode_count": np.array([len(e) for e in episodes], np.int32),
            "block_step": np.asarray(self.block_step, np.int64),
            "loss": _cat(self.loss, num_points),
            "eval_step": np.asarray(self.eval_step, np.int64),
            "eval_return": (
                np.stack(self.eval_return, axis=1)[:num_points]
                if self.eval_return
                else np.zeros((num_points, 0), np.float32)
            ),
        }
        for name, values in self.head.items():
            out[name] = _cat(values, num_points)
        return out


def _cat(values: Sequence[np.ndarray], num_points: int) -> np.ndarray:
    if not values:
        return np.zeros((num_points, 0), np.float32)
    return np.concatenate(values, axis=1)[:num_points]

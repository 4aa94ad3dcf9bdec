"""The host's record of a run: every chunk's metrics, gathered as plain NumPy.

One representation, :meth:`History.arrays`, serves both the checkpoint (all padded
points, every episode) and the results (the real points, the episode budget), and
:meth:`History.from_arrays` reads a checkpoint's back.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

SHARED = ("block_step", "eval_step")  # one axis for every point
BAD_FRACTION = 0.9  # bsuite deep_sea: solved once fewer than 90% of episodes were bad


def learning_time(
    returns: Sequence[float], solve_return: float, bad_fraction: float = BAD_FRACTION
) -> int | None:
    """bsuite's deep_sea learning time with the bad episodes those whose return is
    below ``solve_return`` (:func:`learning_time_of`)."""
    return learning_time_of(
        np.asarray(returns, np.float64) < solve_return, bad_fraction
    )


def learning_time_of(
    bad: Sequence[bool], bad_fraction: float = BAD_FRACTION
) -> int | None:
    """bsuite's deep_sea learning time: the first episode (1-based) at which the
    fraction of the episodes so far that were bad (``bad``, one flag per episode in
    order) falls below ``bad_fraction``; ``None`` if that never happens."""
    bad = np.asarray(bad, bool)
    if bad.size == 0:
        return None
    fraction = np.cumsum(bad) / np.arange(1, bad.size + 1)
    hits = np.flatnonzero(fraction < bad_fraction)
    return int(hits[0]) + 1 if hits.size else None


def first_run(passed: Sequence[bool], length: int) -> int | None:
    """The index of the first of ``length`` consecutive True flags in ``passed`` (in
    order); ``None`` if there is no such run."""
    run = 0
    for i, ok in enumerate(np.asarray(passed, bool)):
        run = run + 1 if ok else 0
        if run == length:
            return i - length + 1
    return None


def bad_episodes(
    returns: np.ndarray, solve_return: float, bad: np.ndarray | None = None
) -> np.ndarray:
    """Which episodes were bad: bsuite's flags ``bad`` where the run recorded them
    (stochastic DeepSea, whose returns are noisy), else a return below
    ``solve_return``."""
    if bad is not None:
        return np.asarray(bad, bool)
    return np.asarray(returns, np.float64) < solve_return


FLAGS = ("episode_bad", "episode_treasure")  # stochastic DeepSea's, per episode


class History:
    """Per point: episodes as ``(end step, return, length)`` and, where the run
    records them (stochastic DeepSea), bsuite's flags ``(bad, treasure)`` per episode;
    per block and evaluation: the step and ``[P]`` arrays."""

    def __init__(self, num_points: int):
        self.num_points = num_points
        self.episodes: list[list[tuple[int, float, int]]] = [
            [] for _ in range(num_points)
        ]
        self.flags: list[list[tuple[bool, bool]]] | None = None  # set by add_steps
        self.block_step: list[int] = []
        self.head: dict[str, list[np.ndarray]] = {}  # name -> [P, blocks] per chunk
        self.loss: list[np.ndarray] = []  # [P, blocks] per chunk
        self.eval_step: list[int] = []
        self.eval_return: list[np.ndarray] = []  # [P] per evaluation

    def add_steps(self, steps, offset: int) -> None:
        """``steps``: StepMetrics with ``[P, K]`` fields, K steps from ``offset``."""
        done = np.asarray(steps.done)
        flagged = steps.episode_bad is not None
        if flagged and self.flags is None:
            self.flags = [[] for _ in range(self.num_points)]
        for p, k in zip(*np.nonzero(done), strict=True):
            self.episodes[p].append(
                (
                    offset + int(k) + 1,
                    float(steps.episode_return[p, k]),
                    int(steps.episode_length[p, k]),
                )
            )
            if flagged:
                flag = (
                    bool(steps.episode_bad[p, k]),
                    bool(steps.episode_treasure[p, k]),
                )
                self.flags[p].append(flag)

    def add_blocks(self, blocks, start_step: int, block_len: int) -> None:
        """``blocks``: BlockMetrics with ``[P, B, ...]`` fields, from ``start_step``."""
        for b in range(blocks.loss.shape[1]):
            offset = start_step + b * block_len
            self.block_step.append(offset)
            steps = blocks.steps._replace(
                **{
                    name: value[:, b]
                    for name, value in blocks.steps._asdict().items()
                    if value is not None
                }
            )
            self.add_steps(steps, offset)
        for name, value in blocks.head._asdict().items():
            self.head.setdefault(name, []).append(np.asarray(value))
        self.loss.append(np.asarray(blocks.loss))

    def add_eval(self, step: int, returns: np.ndarray) -> None:
        """``returns``: ``[P, eval_episodes]``."""
        self.eval_step.append(step)
        self.eval_return.append(np.asarray(returns).mean(axis=-1))

    def episode_counts(self) -> np.ndarray:
        return np.array([len(e) for e in self.episodes])

    def all_solved(self, num_points: int, solve_return: float) -> bool:
        """Whether each of the first ``num_points`` points has a learning time, its
        bad episodes by :func:`bad_episodes`."""
        for p, episodes in enumerate(self.episodes[:num_points]):
            flags = None if self.flags is None else [b for b, _ in self.flags[p]]
            bad = bad_episodes([r for _, r, _ in episodes], solve_return, flags)
            if learning_time_of(bad) is None:
                return False
        return True

    def all_tests_passed(self, num_points: int, solve_return: float, run: int) -> bool:
        """Whether each of the first ``num_points`` points has passed ``run`` greedy
        evaluations in a row, each's mean return at least ``solve_return``
        (:func:`first_run`)."""
        if not self.eval_return:
            return False
        passed = np.stack(self.eval_return, axis=1)[:num_points] >= solve_return
        return all(first_run(row, run) is not None for row in passed)

    def recent_return(self, num_points: int, window: int = 20) -> float:
        recent = [r for e in self.episodes[:num_points] for _, r, _ in e[-window:]]
        return float(np.mean(recent)) if recent else float("nan")

    def last_losses(self) -> tuple[np.ndarray, list[int]]:
        """The last chunk's mean TD loss per block ``[P, B]`` and its blocks' steps."""
        loss = self.loss[-1]
        return loss, self.block_step[-loss.shape[1] :]

    def arrays(
        self, num_points: int | None = None, episode_limit: int = 0
    ) -> dict[str, np.ndarray]:
        """Dense arrays with a leading ``[P]`` (all points unless ``num_points``);
        episodes past ``episode_limit`` (if not 0) are left out, returns NaN-padded."""
        num_points = self.num_points if num_points is None else num_points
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
        if self.flags is not None:
            for i, name in enumerate(FLAGS):
                flag = np.zeros((num_points, longest), bool)
                for p, eps in enumerate(episodes):
                    flag[p, : len(eps)] = [f[i] for f in self.flags[p][: len(eps)]]
                out[name] = flag
        for name, values in self.head.items():
            out[name] = _cat(values, num_points)
        return out

    @classmethod
    def from_arrays(
        cls, num_points: int, data: Mapping[str, np.ndarray], head_names: Sequence[str]
    ) -> History:
        """The inverse of :meth:`arrays` over all points."""
        history = cls(num_points)
        counts = data["episode_count"]
        for p in range(num_points):
            history.episodes[p] = [
                (int(end), float(ret), int(length))
                for end, ret, length in zip(
                    data["episode_end_step"][p, : counts[p]],
                    data["episode_return"][p, : counts[p]],
                    data["episode_length"][p, : counts[p]],
                    strict=True,
                )
            ]
        if FLAGS[0] in data:
            history.flags = [
                list(
                    zip(
                        (bool(v) for v in data[FLAGS[0]][p, : counts[p]]),
                        (bool(v) for v in data[FLAGS[1]][p, : counts[p]]),
                        strict=True,
                    )
                )
                for p in range(num_points)
            ]
        history.block_step = [int(v) for v in data["block_step"]]
        history.eval_step = [int(v) for v in data["eval_step"]]
        if data["loss"].shape[1]:
            history.loss = [data["loss"]]
            # A checkpoint saved before a metric existed: NaN for its blocks so far.
            missing = np.full(data["loss"].shape, np.nan, np.float32)
            history.head = {name: [data.get(name, missing)] for name in head_names}
        history.eval_return = list(np.moveaxis(data["eval_return"], 1, 0))
        return history


def _cat(values: Sequence[np.ndarray], num_points: int) -> np.ndarray:
    if not values:
        return np.zeros((num_points, 0), np.float32)
    return np.concatenate(values, axis=1)[:num_points]

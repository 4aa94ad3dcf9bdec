"""Shared test setup: the float64 reference on the path, and seeded problem makers."""

from __future__ import annotations

import os
import sys

# The float64 reference does many small (D <= 1000) LAPACK calls; OpenBLAS threads only
# slow those down (by 10-50x on a busy 2-core machine). Set before numpy is imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# The suite compiles far more than it runs (a tiny run spends ~80% of its time in XLA's
# compile), so it compiles with LLVM's optimisations off: about half the compile time.
# The programs' semantics are the same (IEEE float32, no fast-math either way); only
# their speed and, possibly, their last bits differ, and no test compares bits with a
# program compiled outside the suite. Subprocesses inherit it (``xla_flags``).
TEST_XLA_FLAGS = "--xla_backend_optimization_level=0"
os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {TEST_XLA_FLAGS}".strip()


def xla_flags(devices: int) -> str:
    """The suite's XLA_FLAGS with ``devices`` host devices, for a subprocess."""
    return f"{os.environ['XLA_FLAGS']} --xla_force_host_platform_device_count={devices}"


import numpy as np  # noqa: E402
import pytest  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))


def make_features(
    rng: np.random.Generator, num_rows: int, num_features: int, kind: str
):
    """``[num_rows, num_features]`` float32 features of one of a few kinds.

    ``gauss`` and ``tanh`` are well conditioned (cond(G) about 10 at 1000 x 256);
    ``network`` are CartPole-like features of a random (4 -> 50 -> D) tanh MLP, whose
    Gram matrix has a continuously decaying spectrum (cond(G) about 1e7).
    """
    if kind == "gauss":
        phi = rng.normal(size=(num_rows, num_features))
    elif kind == "tanh":
        phi = np.tanh(2 * rng.normal(size=(num_rows, num_features)))
    elif kind == "network":
        state = rng.normal(size=(num_rows, 4))
        hidden = np.maximum(state @ rng.normal(size=(4, 50)) / 2, 0)
        phi = np.tanh(hidden @ rng.normal(size=(50, num_features)) / np.sqrt(50))
    else:
        raise ValueError(kind)
    return phi.astype(np.float32)


def make_regression(
    rng: np.random.Generator,
    num_rows: int,
    num_features: int,
    kind: str = "gauss",
    noise: float = 0.3,
):
    """``(phi [N, D], y [N], prior_mean [D])`` float32, ``y = phi w + noise``."""
    phi = make_features(rng, num_rows, num_features, kind)
    weights = rng.normal(size=num_features)
    y = phi @ weights + noise * rng.normal(size=num_rows)
    prior_mean = weights + rng.normal(size=num_features)
    return phi, y.astype(np.float32), prior_mean.astype(np.float32)


def make_per_action(
    rng: np.random.Generator,
    num_actions: int,
    num_rows: int,
    num_features: int,
    kind: str = "gauss",
    action_probs=None,
):
    """``(phi [A, N, D], y [A, N], prior_mean [A, D], mask [A, N])`` float32.

    Each row is taken by one action, drawn with ``action_probs``, and about one row in
    ten is masked out for every action, as an agent's invalid transitions would be.
    """
    phi, y, prior_mean = [], [], []
    for _ in range(num_actions):
        p, t, m = make_regression(rng, num_rows, num_features, kind)
        phi.append(p)
        y.append(t)
        prior_mean.append(m)
    actions = rng.choice(num_actions, size=num_rows, p=action_probs)
    valid = rng.random(num_rows) > 0.1
    mask = (actions[None, :] == np.arange(num_actions)[:, None]) & valid[None, :]
    return np.stack(phi), np.stack(y), np.stack(prior_mean), mask.astype(np.float32)


@pytest.fixture
def rng(request) -> np.random.Generator:
    """A generator seeded from the test's name, so every test draws its own data."""
    seed = sum(ord(c) * (i + 1) for i, c in enumerate(request.node.name))
    return np.random.default_rng(seed)


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs():
    """Frees each module's compiled programs when it ends. A whole test run otherwise
    keeps every XLA:CPU executable it made (4 GB by test_train, and one full run on a
    2-core machine aborted inside XLA's compile there); modules share none in-process.
    """
    yield
    import jax

    from ipblr_jax.harness import runner

    runner._COMPILED.clear()
    jax.clear_caches()


# The suite's files, slowest first (measured with ``--durations``), so that the two
# workers, each taking whole files (``--dist loadfile``, with xdist's own reordering
# by test count off in pyproject.toml), start on the longest and finish together; a
# file not listed runs after these. Only the order of files changes, never the order
# of the tests within one.
SLOW_FIRST = (
    "test_train.py",
    "test_resume.py",
    "test_paper.py",
    "test_cli.py",
    "test_distributed.py",
    "test_bootdqn.py",
    "test_make_train.py",
    "test_su.py",
    "test_deep.py",
    "test_behaviour.py",
)


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(SLOW_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(SLOW_FIRST)))

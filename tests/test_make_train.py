"""``make_train``: the README's block verbatim, and the same program as the runner's."""

from __future__ import annotations

import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ipblr_jax import default_hparams, make_config, make_train
from ipblr_jax.harness.runner import Run, RunSpec

README = Path(__file__).parents[1] / "README.md"


def readme_block() -> str:
    """The ``python`` block of the README's section "Train seeds in one call"."""
    text = README.read_text()
    section = text[text.index("## Train seeds in one call") :]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_readme_block_trains_8_seeds(capsys):
    namespace: dict = {}
    exec(compile(readme_block(), "README make_train block", "exec"), namespace)
    returns, done = namespace["returns"], namespace["done"]
    assert returns.shape == done.shape and returns.shape[0] == 8
    assert returns.shape[1] == 500 + 7 * 500  # warm-up + 7 whole blocks
    assert np.all(np.asarray(done).sum(-1) >= 1)  # every seed ends episodes
    printed = capsys.readouterr().out
    means = [float(v) for v in re.findall(r"[-\d.]+", printed)]
    assert len(means) == 8 and all(np.isfinite(means))
    assert len(set(means)) > 1  # the seeds differ


def test_make_train_is_the_runners_program():
    """One seed through ``make_train`` (vmapped over a batch of one point, as the
    runner batches its points) and through the chunked runner (2 chunks of 1 block):
    the same warm-up, bit for bit, and the same first refit to float32 rounding.

    At XLA's default optimisation the two agree bit for bit to the end (seen for
    ipblr and dqn); the suite compiles without LLVM's optimisations, which picks
    other kernels for the two programs, and a Thompson draw through eigenvectors
    that differ in their last bits then acts otherwise from the first block on.
    """
    config = make_config(
        "CartPole",
        "ipblr",
        hidden=16,
        feature_dim=8,
        buffer_size=512,
        batch_size=16,
        warmup=64,
        blr_size=64,
        blr_every=64,
        max_steps_in_episode=50,
        eval_episodes=1,
    )
    hp = default_hparams("ipblr")
    steps = 64 + 2 * 64
    keys = jax.random.fold_in(jax.random.key(0), 0)[None]
    points = jax.tree.map(lambda v: jnp.full((1,), v, jnp.float32), hp)
    out = jax.jit(jax.vmap(make_train(config, steps)))(keys, points)
    out = jax.tree.map(lambda x: x[0], out)
    spec = RunSpec(
        config,
        (hp,),
        seeds=1,
        steps=steps,
        episodes=0,
        chunk_blocks=1,
        eval_every=10**9,
    )
    metrics = Run(spec).run()
    np.testing.assert_array_equal(  # the warm-up's episodes
        np.asarray(out.warmup.episode_return)[np.asarray(out.warmup.done)],
        metrics["episode_return"][0, 0][metrics["episode_end_step"][0, 0] <= 64],
    )
    assert out.blocks.head.beta.shape == metrics["beta"][0, 0].shape == (2,)
    for name in ("beta", "mse_prior", "mse_first", "mse_last", "trace"):
        np.testing.assert_allclose(
            np.asarray(getattr(out.blocks.head, name))[0],
            metrics[name][0, 0, 0],
            rtol=1e-4,
            err_msg=name,
        )


def test_make_train_refuses_a_budget_inside_the_warmup():
    config = make_config("CartPole", "dqn", warmup=100, buffer_size=1000)
    try:
        make_train(config, 99)
    except ValueError as error:
        assert "num_steps must be at least the warm-up (100), got 99" in str(error)
    else:
        raise AssertionError("no error")

"""Reliability: checkpoint files, resume after SIGKILL and Ctrl-C, and refusals.

The command runs in subprocesses on one CPU device; the tiny sweep has the shapes of
``test_cli``'s, so that the test run's compile cache serves both. A resumed run must
give the same ``metrics.npz``, bit for bit, as an uninterrupted one.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from test_cli import run_command, subprocess_env, tiny_for, with_args

from experiments.command import run as run_cli
from ipblr_jax.harness import checkpoint

CHUNKS = 20  # 2 blocks of 200 steps each, after a warm-up of 200
RESUME = with_args(
    "beta=[0.1,1]", "lr=1e-3", "chunk_blocks=2", f"steps={200 + 400 * CHUNKS}"
)
RESULT_FILES = ("summary.json", "metrics.npz", "curves.png")


def test_checkpoint_round_trip_is_bit_exact(tmp_path):
    arrays = {
        "a": np.arange(6, dtype=np.float32).reshape(2, 3) / 7,
        "b": np.array([1, -2], np.int64),
        "flag": np.array([True, False]),
        "key": np.array([[0, 4294967295]], np.uint32),
        "text": np.array("{}"),
        "empty": np.zeros((3, 0), np.float32),
    }
    path = tmp_path / "c.npz"
    checkpoint.save(path, arrays)
    loaded = checkpoint.load(path)
    assert loaded.keys() == arrays.keys()
    for name, value in arrays.items():
        assert loaded[name].dtype == value.dtype and loaded[name].shape == value.shape
        assert loaded[name].tobytes() == value.tobytes()
    assert [p.name for p in tmp_path.iterdir()] == ["c.npz"]  # no temporary left


@pytest.mark.parametrize("damage", ["truncate", "flip", "empty"])
def test_a_damaged_checkpoint_is_named(tmp_path, damage):
    path = tmp_path / "c.npz"
    checkpoint.save(path, {"x": np.arange(1000.0)})
    data = bytearray(path.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "flip":
        data[len(data) // 2] ^= 0xFF
    else:
        data = bytearray()
    path.write_bytes(bytes(data))
    with pytest.raises(
        checkpoint.CheckpointError, match=f"checkpoint {path} is corrupt"
    ):
        checkpoint.load(path)
    assert path.read_bytes() == bytes(data)


def test_a_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "c.npz"
    checkpoint.save(path, {"x": np.ones(3)})
    before = path.read_bytes()

    def broken_savez(file, **arrays):
        file.write(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken_savez)
    with pytest.raises(OSError, match="disk full"):
        checkpoint.save(path, {"x": np.zeros(3)})
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["c.npz"]


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    return subprocess_env(tmp_path_factory)


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory, env) -> Path:
    """The folder of the same command, never interrupted (shared: do not modify)."""
    out = tmp_path_factory.mktemp("reference") / "out"
    result = run_command([*RESUME, f"out={out}"], env)
    assert result.returncode == 0, result.stderr
    return out


@pytest.fixture(scope="module")
def reference(reference_run):
    """The metrics of the uninterrupted command."""
    return load_metrics(reference_run)


def load_metrics(out: Path) -> dict[str, np.ndarray]:
    with np.load(out / "metrics.npz") as data:
        return {name: data[name] for name in data.files}


def assert_bitwise_equal(a: dict, b: dict) -> None:
    assert sorted(a) == sorted(b)
    for name in a:
        assert a[name].dtype == b[name].dtype and a[name].shape == b[name].shape, name
        assert a[name].tobytes() == b[name].tobytes(), name


def start(args, env, log: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "experiments.run", *args],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=log.open("w"),
        cwd=Path(__file__).resolve().parents[1],
    )


def wait_for_chunks(process, path: Path, chunks: int, timeout: float = 240) -> int:
    """Poll the checkpoint (replaced atomically) until it counts ``chunks`` chunks."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert process.poll() is None, f"the run ended before chunk {chunks}"
        try:
            with np.load(path) as data:
                done = int(data["counters"][0])
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            done = -1
        if done >= chunks:
            return done
        time.sleep(0.005)
    process.kill()
    raise AssertionError(f"no checkpoint of chunk {chunks} within {timeout} s")


def test_sigkill_then_the_same_command_resumes_bit_exact(reference, tmp_path, env):
    out = tmp_path / "out"
    args = [*RESUME, f"out={out}"]
    process = start(args, env, tmp_path / "log")
    wait_for_chunks(process, out / "checkpoint.npz", 2)
    process.kill()
    assert process.wait() == -signal.SIGKILL
    with np.load(out / "checkpoint.npz") as data:
        assert 2 <= int(data["counters"][0]) < CHUNKS
    assert not any((out / name).exists() for name in RESULT_FILES)

    result = run_command(args, env)
    assert result.returncode == 0, result.stderr
    assert "ipblr: resuming at step" in result.stderr
    assert_bitwise_equal(load_metrics(out), reference)
    assert not list(out.glob(".*.tmp"))


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory, env):
    """A run stopped by SIGINT after its first chunk: (out, args, result, chunks)."""
    out = tmp_path_factory.mktemp("interrupted") / "out"
    args = [*RESUME, f"out={out}"]
    log = out.parent / "log"
    process = start(args, env, log)
    wait_for_chunks(process, out / "checkpoint.npz", 1)
    process.send_signal(signal.SIGINT)
    returncode = process.wait(timeout=120)
    with np.load(out / "checkpoint.npz") as data:
        counters = data["counters"]
    return out, args, returncode, log.read_text(), counters


def test_ctrl_c_saves_a_checkpoint_and_says_how_to_resume(interrupted):
    out, args, returncode, stderr, counters = interrupted
    assert returncode == 130, stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith(f"interrupted, checkpoint of step {counters[1]} saved in ")
    assert "to resume, run the same command: python -m experiments.run" in last
    assert f"out={out}" in last and "Traceback" not in stderr
    assert 1 <= counters[0] < CHUNKS
    assert (out / "config.json").exists()
    assert not any((out / name).exists() for name in RESULT_FILES)


def copy_of(interrupted, tmp_path: Path) -> tuple[Path, list[str]]:
    out, args, *_ = interrupted
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    return copy, [w for w in args if not w.startswith("out=")] + [f"out={copy}"]


def test_a_corrupt_checkpoint_is_an_error_naming_it(interrupted, tmp_path, capsys):
    out, args = copy_of(interrupted, tmp_path)
    path = out / "checkpoint.npz"
    with path.open("r+b") as file:
        file.truncate(path.stat().st_size // 2)
    damaged = path.read_bytes()
    before = sorted(p.name for p in out.iterdir())
    assert run_cli.main(args) == 2
    err = capsys.readouterr().err
    assert f"checkpoint {path} is corrupt or truncated" in err and "resume=false" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert path.read_bytes() == damaged
    assert sorted(p.name for p in out.iterdir()) == before


def test_another_config_on_resume_is_an_error(interrupted, tmp_path, capsys):
    out, args = copy_of(interrupted, tmp_path)
    before = (out / "checkpoint.npz").read_bytes()
    changed = [w for w in args if not w.startswith("feature_dim=")] + ["feature_dim=8"]
    assert run_cli.main(changed) == 2
    err = capsys.readouterr().err
    assert "holds an unfinished run with another config" in err
    assert "feature_dim: 16 -> 8" in err and "resume=false" in err
    # Without config.json, the checkpoint's own config is compared.
    (out / "config.json").unlink()
    assert run_cli.main(changed) == 2
    err = capsys.readouterr().err
    assert f"checkpoint {out / 'checkpoint.npz'} holds another config" in err
    assert (out / "checkpoint.npz").read_bytes() == before


def test_an_unfinished_folder_of_another_schema_is_one_line(
    interrupted, tmp_path, capsys
):
    """A config.json that does not parse (here: the flat schema's ``prior`` in
    ``static``) is named with its field; nothing in the folder changes."""
    out, args = copy_of(interrupted, tmp_path)
    config = json.loads((out / "config.json").read_text())
    config["runs"][0]["static"]["prior"] = "informative"
    (out / "config.json").write_text(json.dumps(config))
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert run_cli.main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {out / 'config.json'} cannot be read: run 0: ")
    assert "unknown field 'prior'" in err and len(err.strip().splitlines()) == 1
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_resume_false_starts_over(interrupted, reference, tmp_path, env):
    out, args = copy_of(interrupted, tmp_path)
    result = run_command([*args, "resume=false"], env)
    assert result.returncode == 0, result.stderr
    assert (
        "resuming" not in result.stderr and "compiling and warming up" in result.stderr
    )
    assert_bitwise_equal(load_metrics(out), reference)


def test_a_new_budget_resumes(interrupted, tmp_path, env):
    out, args = copy_of(interrupted, tmp_path)
    args = [w for w in args if not w.startswith("steps=")] + ["steps=4200"]  # 10 chunks
    result = run_command(args, env)
    assert result.returncode == 0, result.stderr
    assert "resuming at step" in result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"][0]["steps"] == 4200
    assert len(load_metrics(out)["block_step"]) == 20


def test_several_runs_checkpoint_apart_and_finished_ones_are_kept(
    reference, tmp_path, env
):
    out = tmp_path / "out"
    # eval_episodes changes only the evaluation: the training program is the cached one.
    args = [*with_args(*RESUME[-4:], "eval_episodes=[2,3]"), f"out={out}"]
    process = start(args, env, tmp_path / "log")
    wait_for_chunks(process, out / "checkpoint-run1.npz", 1)
    process.kill()
    assert process.wait() == -signal.SIGKILL
    assert (out / "checkpoint-run0.npz").exists() and not (
        out / "checkpoint.npz"
    ).exists()

    result = run_command(args, env)
    assert result.returncode == 0, result.stderr
    first = f"[1/2] ipblr eval_episodes=2: resuming at step {200 + 400 * CHUNKS}"
    assert first in result.stderr
    assert "[1/2] ipblr eval_episodes=2: step" not in result.stderr  # not rerun
    assert "[2/2] ipblr eval_episodes=3: resuming at step" in result.stderr
    metrics = load_metrics(out)
    assert list(metrics["labels"]) == ["ipblr eval_episodes=2", "ipblr eval_episodes=3"]
    run0 = {k[5:]: v for k, v in metrics.items() if k.startswith("run0/")}
    run0.pop("point_labels")
    expected = {
        k: v for k, v in reference.items() if k not in ("labels", "point_labels")
    }
    assert_bitwise_equal(run0, expected)
    assert metrics["run1/eval_return"].shape[:2] == (2, 2)


# A run whose chunks take seconds: 100 blocks of 200 steps each, 2 chunks. The signal
# is sent as soon as chunk 1's checkpoint appears, so it lands in chunk 2 (or just
# before it starts): finishing that chunk would save chunk 2.
LONG_CHUNKS = with_args("chunk_blocks=100", f"steps={200 + 2 * 100 * 200}")


def test_sigterm_mid_chunk_exits_at_once_and_resumes_bit_exact(tmp_path, env):
    reference_out = tmp_path / "reference"
    result = run_command([*LONG_CHUNKS, f"out={reference_out}"], env)
    assert result.returncode == 0, result.stderr
    out = tmp_path / "out"
    args = [*LONG_CHUNKS, f"out={out}"]
    process = start(args, env, tmp_path / "log")
    wait_for_chunks(process, out / "checkpoint.npz", 1)
    sent = time.monotonic()
    process.send_signal(signal.SIGTERM)
    returncode = process.wait(timeout=60)
    elapsed = time.monotonic() - sent
    stderr = (tmp_path / "log").read_text()
    assert returncode == 128 + signal.SIGTERM, stderr
    assert elapsed < 3.0, f"took {elapsed:.1f} s to stop"
    with np.load(out / "checkpoint.npz") as data:
        assert int(data["counters"][0]) == 1  # the chunk in flight was abandoned
    assert "interrupted, checkpoint of step 20200 saved" in stderr
    assert not any((out / name).exists() for name in RESULT_FILES)

    result = run_command(args, env)
    assert result.returncode == 0, result.stderr
    assert "resuming at step 20200" in result.stderr
    assert_bitwise_equal(load_metrics(out), load_metrics(reference_out))


def test_a_finished_run_keeps_its_agents_not_its_buffer(
    reference_run, reference, tmp_path, env
):
    from experiments.command.trained import load_agents

    small = reference_run  # the same command, without keep_buffer
    kept = tmp_path / "kept"
    result = run_command([*RESUME, f"out={kept}", "keep_buffer=true"], env)
    assert result.returncode == 0, result.stderr
    small_names = set(checkpoint.load(small / "checkpoint.npz"))
    kept_names = set(checkpoint.load(kept / "checkpoint.npz"))
    assert not any(name.startswith("state/buffer/") for name in small_names)
    assert {n for n in kept_names if not n.startswith("state/buffer/")} == small_names
    assert (small / "checkpoint.npz").stat().st_size < (
        kept / "checkpoint.npz"
    ).stat().st_size / 2
    assert_bitwise_equal(load_metrics(kept), reference)  # keep_buffer changes nothing

    agents = load_agents(small)
    summary = json.loads((small / "summary.json").read_text())
    labels = [p["label"] for p in summary["points"] for _ in range(2)]
    assert [a.label for a in agents] == labels  # H = 2 points x 2 seeds
    assert [a.seed_index for a in agents] == [0, 1, 0, 1]
    assert [a.hparams.options.beta for a in agents] == [0.1, 0.1, 1.0, 1.0]
    import jax

    obs = np.zeros((3, 4), np.float32)
    for agent in agents:
        q = np.asarray(agent.q_values(obs))
        assert q.shape == (3, 2) and np.all(np.isfinite(q))
        np.testing.assert_array_equal(agent.greedy(obs), q.argmax(-1))
        # the greedy head is the posterior mean: phi(s) @ m
        phi = agent.agent.module.apply(agent.state.params, obs)
        np.testing.assert_allclose(q, phi @ agent.state.posterior.mean.T, rtol=1e-5)
        draws = {int(agent.explore(jax.random.key(k), obs[0])) for k in range(20)}
        assert draws <= {0, 1}
    # the README's example runs on this folder as written
    readme = (Path(__file__).parents[1] / "README.md").read_text()
    start = readme.index("```python\nimport jax\nfrom experiments.command.trained")
    block = readme[start + len("```python\n") : readme.index("```", start + 10)]
    namespace = {"run_folder": str(small)}
    exec(compile(block, "README trained-agent example", "exec"), namespace)
    assert namespace["q"].shape == (3, 2) and namespace["greedy"].shape == (3,)
    # the two seeds of a point are different agents
    assert not np.array_equal(
        agents[0].state.posterior.mean, agents[1].state.posterior.mean
    )
    # and the same agents as kept with the buffer
    for a, b in zip(agents, load_agents(kept), strict=True):
        np.testing.assert_array_equal(a.state.posterior.mean, b.state.posterior.mean)


def test_load_agents_drops_the_padding_points(reference_run, tmp_path):
    """Points that do not divide over the devices are padded, and the snapshot
    keeps the padding rows after the run's own (3 seeds on 2 devices: 4 rows):
    load_agents gives the run's points alone, the same agents."""
    from experiments.command.trained import load_agents

    padded = tmp_path / "padded"
    shutil.copytree(reference_run, padded)
    data = checkpoint.load(padded / "checkpoint.npz")
    for name, value in data.items():
        if name.startswith("state/agent/"):
            data[name] = np.concatenate([value, value[:1]])  # a padding point
    checkpoint.save(padded / "checkpoint.npz", data)
    agents, again = load_agents(reference_run), load_agents(padded)
    assert len(again) == len(agents) == 4
    for a, b in zip(agents, again, strict=True):
        assert (a.label, a.seed_index) == (b.label, b.seed_index)
        np.testing.assert_array_equal(a.state.posterior.mean, b.state.posterior.mean)


def test_each_familys_trained_agent_is_its_own_state(tmp_path, env):
    """A dqn folder's agents hold dqn's state (its networks, no head); they act
    epsilon-greedily, at the final epsilon by default."""
    from experiments.command.trained import load_agents

    out = tmp_path / "dqn"
    result = run_command(tiny_for("dqn", "steps=2200", f"out={out}"), env)
    assert result.returncode == 0, result.stderr
    agents = load_agents(out)
    assert [a.seed_index for a in agents] == [0, 1]
    obs = np.zeros((3, 4), np.float32)
    for agent in agents:
        assert type(agent.state).__name__ == "QState"
        assert not hasattr(agent.state, "posterior")
        assert set(agent.hparams.flat()) == {
            "lr",
            "gamma",
            "eps_start",
            "eps_end",
            "eps_decay_steps",
        }
        q = np.asarray(agent.q_values(obs))
        assert q.shape == (3, 2) and np.all(np.isfinite(q))
        np.testing.assert_array_equal(agent.greedy(obs), q.argmax(-1))
        import jax

        # at the final epsilon (0.01), nearly every action is the greedy one
        acts = [int(agent.explore(jax.random.key(k), obs[0])) for k in range(50)]
        assert acts.count(int(agent.greedy(obs)[0])) >= 45
        acts = [int(agent.explore(jax.random.key(k), obs[0], 0)) for k in range(50)]
        assert set(acts) == {0, 1}  # epsilon 1 at step 0: uniform actions

"""Several processes: two ``python -m experiments.run`` processes on one machine
(jax.distributed with CPU collectives, one device each) against one process with two
devices, a kill and a resume, and the keys' bad input."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import xla_flags
from test_cli import run_command, subprocess_env, with_args

from experiments.command import folder
from experiments.command import run as run_cli
from ipblr_jax.harness.distributed import Processes

ROOT = Path(__file__).resolve().parents[1]
# Long enough (20 chunks) that the kill lands mid-run; tiny, so it compiles fast.
WORDS = with_args("steps=4000", "chunk_blocks=1", "hidden=16", "feature_dim=8")


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("localhost", 0))
        return sock.getsockname()[1]


def launch(out: Path, env: dict, tmp: Path, tag: str) -> list[subprocess.Popen]:
    """Processes 0 and 1 of one 2-process command, their output in ``tmp``."""
    coordinator = f"localhost:{free_port()}"
    procs = []
    for i in range(2):
        words = [*WORDS, f"out={out}", f"coordinator={coordinator}"]
        words += ["num_processes=2", f"process_id={i}"]
        log = (tmp / f"{tag}{i}.log").open("w")
        procs.append(
            subprocess.Popen(
                [sys.executable, "-m", "experiments.run", *words],
                env=env,
                cwd=ROOT,
                stdout=log,
                stderr=subprocess.STDOUT,
            )
        )
    return procs


def finish(procs, timeout=300) -> list[int]:
    deadline = time.monotonic() + timeout
    codes = []
    for proc in procs:
        try:
            codes.append(proc.wait(max(deadline - time.monotonic(), 1)))
        except subprocess.TimeoutExpired:
            for p in procs:
                p.kill()
            raise
    return codes


def test_two_processes_match_one_and_resume_after_a_kill(tmp_path, tmp_path_factory):
    """Each process feeds its own point; the outputs equal one process with two
    devices (bit for bit here; float32 rounding is all that may differ), after
    process 1 is killed mid-run and both are started again."""
    env = subprocess_env(tmp_path_factory)
    one_out = tmp_path / "one"
    two_out = tmp_path / "two"
    two = launch(two_out, env, tmp_path, "first")
    shard = two_out / "checkpoint.p1of2.step1000.npz"
    deadline = time.monotonic() + 300
    while not shard.exists() and two[1].poll() is None:
        assert time.monotonic() < deadline, "no checkpoint of step 1000 appeared"
        time.sleep(0.02)
    two[1].send_signal(signal.SIGKILL)
    codes = finish(two)
    assert codes == [4, -signal.SIGKILL]
    lines = (tmp_path / "first0.log").read_text().strip().splitlines()
    assert lines[-1].startswith("error: another process of this run stopped")
    assert "Traceback" not in "\n".join(lines)
    assert not (two_out / folder.SUMMARY).exists()

    # Another layout is refused, in one line, before anything is written.
    refused = run_command([*WORDS, f"out={two_out}"], env)
    assert refused.returncode == 2
    assert refused.stderr.strip().splitlines() == [
        f"error: out {str(two_out)!r} holds checkpoints saved by 2 process(es), and "
        "this command runs 1: rerun it with num_processes=2 to resume, or pass "
        "resume=false to start over"
    ]

    assert finish(launch(two_out, env, tmp_path, "again")) == [0, 0]
    one = run_command([*WORDS, f"out={one_out}"], {**env, "XLA_FLAGS": xla_flags(2)})
    assert one.returncode == 0, one.stderr
    log = (tmp_path / "again0.log").read_text()
    resumed = int(log.split("resuming at step ")[1].split()[0])
    assert 1000 <= resumed < 4000
    assert "resuming" not in (tmp_path / "again1.log").read_text()  # only 0 prints
    a = np.load(one_out / folder.METRICS)
    b = np.load(two_out / folder.METRICS)
    assert sorted(a.files) == sorted(b.files)
    for key in a.files:
        if a[key].dtype.kind == "f":
            np.testing.assert_allclose(b[key], a[key], rtol=1e-6, err_msg=key)
        else:
            np.testing.assert_array_equal(b[key], a[key], err_msg=key)
    # A finished run looks as it does with one process: the agents, no shard files.
    assert sorted(p.name for p in two_out.glob("checkpoint*")) == ["checkpoint.npz"]


def test_the_newest_step_every_process_holds():
    assert folder.newest_common_step([[200, 400], [200, 400]]) == 400
    assert folder.newest_common_step([[200, 400, 600], [200, 400]]) == 400
    assert folder.newest_common_step([[400], [200]]) is None
    assert folder.newest_common_step([[], [200]]) is None


@pytest.mark.parametrize(
    ("words", "message"),
    [
        (["num_processes=0"], "num_processes must be an integer >= 1, got 0"),
        (["num_processes=2", "process_id=2"], "process_id must be 0 to 1, got 2"),
        (["process_id=-1"], "process_id must be an integer >= 0, got -1"),
        (["coordinator=localhost"], "coordinator must be HOST:PORT"),
        (["coordinator=host:99999"], "coordinator must be HOST:PORT"),
        (["num_processes=two"], "num_processes must be an integer, got 'two'"),
        (["distributed=maybe"], "distributed must be true or false, got 'maybe'"),
    ],
)
def test_bad_process_keys_are_one_line(words, message):
    with pytest.raises(ValueError, match="^" + message.replace("(", r"\(")):
        Processes.from_words(["env=CartPole", *words])


def test_process_keys_need_the_program(capsys, tmp_path):
    """In-process main cannot start jax.distributed (JAX already runs here)."""
    code = run_cli.main(["num_processes=2", "process_id=0", f"out={tmp_path / 'x'}"])
    assert code == 2
    assert capsys.readouterr().err.startswith(
        "error: coordinator, num_processes, process_id and distributed work only with "
        "python -m experiments.run"
    )
    assert not (tmp_path / "x").exists()


def test_keep_buffer_needs_one_process(capsys):
    code = run_cli.main(["num_processes=1", "keep_buffer=true"])
    assert code == 2
    assert "keep_buffer=true needs one process" in capsys.readouterr().err

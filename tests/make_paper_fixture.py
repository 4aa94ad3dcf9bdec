"""Makes ``tests/fixtures/paper``: every figure of ``experiments.paper`` on CartPole at
a tiny size (2 seeds, 8 episodes of at most 16 steps, a tiny network), made by the
figure commands themselves; only the small files of each run folder are kept.

Run from the repository root: ``python tests/make_paper_fixture.py`` (about 6 minutes
on 2 cores). ``tests/test_paper.py`` reads the fixture, and checks that its configs
are the ones today's commands would write.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "fixtures" / "paper"
TINY = [
    "hidden=8",
    "feature_dim=8",
    "buffer_size=1024",
    "batch_size=16",
    "blr_size=32",
    "warmup=32",
    "blr_every=32",
    "eval_episodes=1",
    "eval_every=100000",
    "max_steps_in_episode=16",
]
SCALE = ["envs=[CartPole]", "seeds=2", "episodes=8"]
FIGURES = ("tuning", "fig2", "ablation", "fig4a", "target", "fig3")
KEPT = ("config.json", "summary.json", "metrics.npz")


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        for figure in FIGURES:
            command = [sys.executable, "-m", "experiments.paper", figure, f"root={tmp}"]
            subprocess.run([*command, *SCALE, *TINY], cwd=ROOT, check=True)
        shutil.rmtree(FIXTURE, ignore_errors=True)
        for summary in sorted(Path(tmp).glob("*/*/summary.json")):
            out = FIXTURE / summary.parent.relative_to(tmp)
            out.mkdir(parents=True)
            for name in KEPT:
                shutil.copy(summary.parent / name, out / name)
    print(f"wrote {FIXTURE}")


if __name__ == "__main__":
    main()

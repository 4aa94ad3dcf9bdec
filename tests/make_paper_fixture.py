"""Makes ``tests/fixtures/paper``: every figure of ``experiments.paper`` on CartPole at
a tiny size (2 seeds, 128 episodes of at most 16 steps, a tiny network), and
``tests/fixtures/deepsea``: ``experiments.deepsea`` tuning, the sizes 10 and 14 and
the prior and draw figures' N = 10 and the control figure's N = 10 and 14 (2 seeds,
210 episodes), made by the figure commands themselves; only the small files of each
run folder are kept. The budgets are the least that hold a warm-up and one block of
an agent without a BLR head (2000 env steps: its block is fixed); the BLR cells refit
every 32 steps (``blr_every`` and ``blr_size`` are the BLR head's own keys, passed to
those cells only).

The paper fixture also holds the figures outside the claims
(``experiments.paper.extra``: bootdqn's tuning, its cell and that cell's next seeds,
su's tuning and its cell, and ipblr's deep cells); ``extra`` remakes only those, on
the fixture's own tuning.

Run from the repository root: ``python tests/make_paper_fixture.py
[paper|deepsea|extra]`` (about 6, 4 and 2 minutes on 2 cores).
``tests/test_paper.py`` reads the fixtures, and checks that their configs are the
ones today's commands would write.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "tests" / "fixtures"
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
SCALE = ["envs=[CartPole]", "seeds=2", "episodes=128"]  # 2048 steps >= 32 + 2000
FIGURES = ("tuning", "fig2", "ablation", "fig4a", "target", "fig3")
DEEPSEA_SCALE = ["seeds=2", "episodes=210"]  # N = 10: 2100 steps >= 32 + 2000
DEEPSEA_TINY = [w for w in TINY if not w.startswith("max_steps")]  # DeepSea: N steps
DEEPSEA_RUNS = (
    ("tuning",),
    ("sizes", "cells=[N10-*,N14-*]"),
    ("prior", "cells=[N10-*]"),
    ("draw", "cells=[N10-*]"),
    ("control", "cells=[N10-*,N14-*]"),
)
KEPT = ("config.json", "summary.json", "metrics.npz")
# bootdqn's cell: 4 seeds in parts of 2, as its 10 run in parts of 5
EXTRA_RUNS = (
    ("bootdqn-tuning",),
    ("bootdqn", "seeds=4", "part_seeds=2"),
    ("su-tuning",),
    ("su",),
    ("deep",),
)


def make(name: str, program: str, runs, words) -> None:
    fixture = FIXTURES / name
    with tempfile.TemporaryDirectory() as tmp:
        for run in runs:
            command = [sys.executable, "-m", program, *run, f"root={tmp}"]
            subprocess.run([*command, *words], cwd=ROOT, check=True)
        shutil.rmtree(fixture, ignore_errors=True)
        for summary in sorted(Path(tmp).glob("*/*/summary.json")):
            out = fixture / summary.parent.relative_to(tmp)
            out.mkdir(parents=True)
            for kept in KEPT:
                shutil.copy(summary.parent / kept, out / kept)
    print(f"wrote {fixture}")


def make_extra() -> None:
    """The paper fixture's figures outside the claims, run on a copy of it (their
    cells read its tuning) by the figure command in this process."""
    from experiments import paper
    from experiments.paper import extra

    fixture = FIXTURES / "paper"
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "paper"
        shutil.copytree(fixture, root)
        for figure in extra.FIGURES:  # remade, not resumed: today's configs
            shutil.rmtree(root / figure, ignore_errors=True)
        for run in EXTRA_RUNS:
            scale = [
                w
                for w in SCALE
                if w.split("=")[0] not in {r.split("=")[0] for r in run}
            ]
            if paper.main([*run, f"root={root}", *scale, *TINY]) != 0:
                raise SystemExit(f"experiments.paper {' '.join(run)} failed")
        for figure in extra.FIGURES:
            shutil.rmtree(fixture / figure, ignore_errors=True)
            for summary in sorted((root / figure).glob("*/summary.json")):
                out = fixture / summary.parent.relative_to(root)
                out.mkdir(parents=True)
                for kept in KEPT:
                    shutil.copy(summary.parent / kept, out / kept)
    print(f"added {', '.join(extra.FIGURES)} to {fixture}")


def main(which: str = "all") -> None:
    if which in ("all", "paper"):
        make("paper", "experiments.paper", [(f,) for f in FIGURES], [*SCALE, *TINY])
    if which in ("all", "paper", "extra"):
        make_extra()
    if which in ("all", "deepsea"):
        words = [*DEEPSEA_SCALE, *DEEPSEA_TINY]
        make("deepsea", "experiments.deepsea", DEEPSEA_RUNS, words)


if __name__ == "__main__":
    main(*sys.argv[1:])

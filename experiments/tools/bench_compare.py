"""Two checkouts' throughput, interleaved: ``experiments.tools.bench`` per agent, best
of N.

    python -m experiments.tools.bench_compare BEFORE AFTER [repeats=3] [seeds=5]
        [steps=20000] [env=CartPole] [agents=ipblr,bdqn,noisynet,dqn,bootdqn]
        [devices=N]

``BEFORE`` and ``AFTER`` are two checkouts of this repository (``git worktree add``).
Each repeat runs every agent once in each checkout, one after the other (``BEFORE``
then ``AFTER`` for the agent, then the next agent), so that a slow spell of the
machine falls on both sides alike; each run is its own process, with the checkout
first on ``PYTHONPATH``. It prints one markdown row per agent: the best env steps/s of
each checkout, their ratio, and the run-to-run spread ((max - min) / max over the
repeats) of each; then ipblr over dqn in each checkout. The last line is JSON.
``devices=N`` runs both sides on N host devices (``XLA_FLAGS``); by default each CPU
core is a device, as in ``experiments.tools.bench``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from experiments import DEVICE_COUNT_FLAG

DEFAULTS = {
    "repeats": "3",
    "seeds": "5",
    "steps": "20000",
    "env": "CartPole",
    "agents": "ipblr,bdqn,noisynet,dqn,bootdqn",
    "devices": "",
}


def parse(argv: list[str]) -> tuple[list[Path], dict[str, str]]:
    """The two checkouts and the options; ``ValueError`` (one line) on bad input."""
    paths = [Path(word) for word in argv if "=" not in word]
    options = dict(DEFAULTS)
    for word in argv:
        if "=" not in word:
            continue
        key, _, value = word.partition("=")
        if key not in DEFAULTS:
            raise ValueError(f"unknown key {key!r}; allowed: {', '.join(DEFAULTS)}")
        options[key] = value
    if len(paths) != 2:
        raise ValueError(f"need two checkouts, BEFORE and AFTER, got {len(paths)}")
    for path in paths:
        if bench_module(path) is None:
            raise ValueError(f"{path} is not a checkout of this repository")
    for key in ("repeats", "seeds", "steps", "devices"):
        if key == "devices" and not options[key]:
            continue
        if not options[key].isdigit() or int(options[key]) < 1:
            raise ValueError(f"{key} must be an integer >= 1, got {options[key]!r}")
    return paths, options


def bench_module(checkout: Path) -> str | None:
    """The bench's module in ``checkout``: ``experiments.tools.bench``, or
    ``experiments.bench`` in a checkout from before the tools had their own package;
    None if it has neither."""
    for module in ("experiments.tools.bench", "experiments.bench"):
        if (checkout / (module.replace(".", "/") + ".py")).is_file():
            return module
    return None


def bench_once(checkout: Path, agent: str, options: dict[str, str]) -> float:
    """One bench run (:func:`bench_module`) of ``agent`` in ``checkout``: env
    steps/s."""
    command = [
        sys.executable,
        "-m",
        bench_module(checkout),
        f"env={options['env']}",
        f"agent={agent}",
        f"seeds={options['seeds']}",
        f"steps={options['steps']}",
    ]
    env = {**os.environ, "PYTHONPATH": str(checkout.resolve())}
    if options["devices"]:
        flag = f"{DEVICE_COUNT_FLAG}={options['devices']}"
        env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} {flag}".strip()
    done = subprocess.run(
        command, cwd=checkout, env=env, capture_output=True, text=True, check=False
    )
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"{checkout}: bench of {agent} failed: {last}")
    report = json.loads(done.stdout.strip().splitlines()[-1])
    return float(report[agent]["steps_per_s"])


def spread(values: list[float]) -> float:
    return (max(values) - min(values)) / max(values)


def main(argv: list[str]) -> int:
    try:
        (before, after), options = parse(argv)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    agents = options["agents"].split(",")
    timings = {agent: {"before": [], "after": []} for agent in agents}
    for repeat in range(int(options["repeats"])):
        for agent in agents:
            for side, checkout in (("before", before), ("after", after)):
                speed = bench_once(checkout, agent, options)
                timings[agent][side].append(speed)
                print(f"# repeat {repeat + 1} {agent} {side}: {speed:.0f}", flush=True)
    print(
        "| agent | before (best) | after (best) | after / before | spread before "
        "| spread after |"
    )
    print("|---|---|---|---|---|---|")
    for agent, sides in timings.items():
        best_before, best_after = max(sides["before"]), max(sides["after"])
        print(
            f"| {agent} | {best_before:,.0f} | {best_after:,.0f} | "
            f"{best_after / best_before:.3f} | {spread(sides['before']):.1%} | "
            f"{spread(sides['after']):.1%} |"
        )
    if "ipblr" in timings and "dqn" in timings:
        for side in ("before", "after"):
            ratio = max(timings["ipblr"][side]) / max(timings["dqn"][side])
            print(f"ipblr / dqn, {side}: {ratio:.3f}")
    print(json.dumps(timings))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

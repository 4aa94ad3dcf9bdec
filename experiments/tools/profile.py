"""Where a chunk's time goes: XLA's own op timings, by the source function of each op.

    python -m experiments.tools.bench env=CartPole agent=[ipblr,dqn] profile=true

runs each agent's warm-up and one BLR block (compiling everything), then traces the
next block with ``jax.profiler`` and adds up the time of every XLA op (a thunk
on CPU, a kernel on GPU) by the Python function that emitted it, read from the
compiled HLO's stack frames: ``train.py:train_step``,
``blr_posterior.py:thompson_sample``, ``cartpole.py:step_env``, ... (the innermost
frame in this project, gymnax or optax); an op of a gradient's transpose is marked
``(backward)``, and an op with no frame is named by its opcode and shape. Tracing
adds a fixed cost to every op, so many small ops look dearer than they are: the
shares rank where the time goes; ``experiments.tools.bench`` measures the throughput.
Loops and calls are containers: their own time is their children's, so they are left
out.
Times are summed over the threads of all devices, so the shares are shares of the CPU
(or GPU) time the ops took.
"""

from __future__ import annotations

import collections
import re
import tempfile
from pathlib import Path

_INSTRUCTION = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*(.*)$")
_OPCODE_AFTER_TYPE = re.compile(r"^\s*([a-z][\w\-]*)\(")
_TABLE_ROW = re.compile(r'^(\d+) (?:"(.*)"|\{(.*)\})$')
_FIELD = re.compile(r"(\w+)=(\d+)")
_FRAME = re.compile(r"stack_frame_id=(\d+)")
_OP_NAME = re.compile(r'op_name="([^"]*)"')
CONTAINERS = ("while", "conditional", "call", "async-start", "async-done")
# The innermost frame in one of these names an op; jax's, flax's own frames do not.
OWN_CODE = ("ipblr_jax", "gymnax", "optax", "experiments")


def hlo_sources(hlo_text: str) -> dict[str, tuple[str, str]]:
    """Instruction name -> (opcode, source label) of an optimized HLO module.

    The label is ``file.py:function`` of the innermost frame of the op's stack (the
    module's ``StackFrames`` table) that lies in this project, gymnax or optax, with
    ``(backward)`` for ops of a gradient's transpose.
    """
    tables: dict[str, dict[int, str]] = collections.defaultdict(dict)
    section = None
    out = {}
    for line in hlo_text.splitlines():
        if line in ("FileNames", "FunctionNames", "FileLocations", "StackFrames"):
            section = line
            continue
        row = _TABLE_ROW.match(line)
        if section and row:
            tables[section][int(row.group(1))] = row.group(2) or row.group(3)
            continue
        if not line.strip():
            continue
        section = None
        match = _INSTRUCTION.match(line)
        if not match:
            continue
        name, rest = match.groups()
        shape, opcode = _type_and_opcode(rest)
        frame = _FRAME.search(rest)
        label = None
        if frame:
            label = _frame_label(tables, int(frame.group(1)))
        op_name = _OP_NAME.search(rest)
        if label and op_name and "transpose(" in op_name.group(1):
            label += " (backward)"
        if not label:  # "(no source: fusion f32[2,64])", "(no source: tuple)"
            label = f"(no source: {opcode} {shape})".replace(" )", ")")
        out[name] = (opcode, label)
    return out


def _type_and_opcode(rest: str) -> tuple[str, str]:
    """``f32[2,64]`` and ``fusion`` of ``f32[2,64]{1,0} fusion(...), ...``; a tuple
    type ``(s32[], ...)`` is skipped whole, to its closing parenthesis."""
    if rest.startswith("("):
        shape = "tuple"
        depth = 0
        end = len(rest)
        for index, char in enumerate(rest):
            if char == "(":
                depth += 1
            elif char == ")":
                depth -= 1
            if depth == 0:
                end = index + 1
                break
    else:
        end = rest.find(" ")
        shape = rest[:end].split("{")[0]
    match = _OPCODE_AFTER_TYPE.match(rest[end:])
    opcode = match.group(1) if match else "?"
    return shape, opcode


def _frame_label(tables, frame_id: int) -> str | None:
    """``file.py:function`` of the innermost frame in :data:`OWN_CODE`."""
    innermost = None
    seen = set()
    while frame_id and frame_id not in seen:
        seen.add(frame_id)
        frame = _fields(tables["StackFrames"].get(frame_id, ""))
        location = _fields(tables["FileLocations"].get(frame["file_location_id"], ""))
        path = tables["FileNames"].get(location["file_name_id"], "")
        function = tables["FunctionNames"].get(location["function_name_id"], "?")
        label = f"{Path(path).name}:{function.split('.')[-1]}"
        if innermost is None:
            innermost = label
        if any(part in path for part in OWN_CODE):
            return label
        parent = frame["parent_frame_id"]
        if parent == frame_id:
            break
        frame_id = parent
    return innermost


def _fields(row: str) -> collections.defaultdict[str, int]:
    """The ``name=number`` fields of a table row; 0 for a field it lacks."""
    fields = collections.defaultdict(int)
    for name, value in _FIELD.findall(row):
        fields[name] = int(value)
    return fields


def op_times(trace_dir: str, sources: dict) -> collections.Counter:
    """Total nanoseconds per source label over every op event in a trace."""
    import jax

    files = sorted(Path(trace_dir).rglob("*.xplane.pb"))
    totals: collections.Counter = collections.Counter()
    for plane in jax.profiler.ProfileData.from_file(str(files[-1])).planes:
        for line in plane.lines:
            for event in line.events:
                if event.name not in sources:
                    continue
                opcode, label = sources[event.name]
                if opcode not in CONTAINERS:
                    totals[label] += event.duration_ns
    return totals


def profile_run(spec, blocks: int = 1, top: int = 20) -> dict:
    """Trace ``blocks`` chunks of one BLR block each (a trace holds an event per op
    and step: a few thousand steps fit in memory) after a compiled first one; print
    and return the time per source label, in microseconds per env step of one
    point."""
    import dataclasses

    import jax

    from ipblr_jax.harness.runner import _COMPILED, Run

    spec = dataclasses.replace(spec, chunk_blocks=1)
    chunks = blocks
    run = Run(spec)
    run.start()
    run.run_chunk()
    sources = {}
    for key, executable in _COMPILED.items():
        if key[0] == spec.static and key[1] == spec.blocks_per_chunk:
            sources.update(hlo_sources(executable.as_text()))
    with tempfile.TemporaryDirectory() as trace_dir:
        jax.profiler.start_trace(trace_dir)
        for _ in range(chunks):
            run.run_chunk()
        jax.profiler.stop_trace()
        totals = op_times(trace_dir, sources)
    steps = chunks * spec.blocks_per_chunk * spec.block_steps * run.num_points
    total = sum(totals.values())
    print(
        f"{spec.static.agent} on {spec.static.env_id}: {chunks} chunks, "
        f"{run.num_points} points, op time {total / 1e6:.0f} ms over all threads, "
        f"{total / 1e3 / steps:.1f} us per env step of one point"
    )
    rows = []
    for label, ns in totals.most_common(top):
        share = ns / total
        rows.append({"source": label, "us_per_step": ns / 1e3 / steps, "share": share})
        print(f"  {ns / 1e3 / steps:7.2f} us {100 * share:5.1f}%  {label}")
    rest = total - sum(ns for _, ns in totals.most_common(top))
    if rest:
        print(f"  {rest / 1e3 / steps:7.2f} us {100 * rest / total:5.1f}%  (the rest)")
    return {"us_per_step": total / 1e3 / steps, "top": rows}

"""The profile's reading of compiled HLO: opcodes, tuple types and source frames."""

from __future__ import annotations

from experiments.tools import profile

TABLES = """HloModule jit_chunk, is_scheduled=true

FileNames
1 "/site-packages/jax/_src/random.py"
2 "/repo/ipblr_jax/blr_posterior.py"
3 "/repo/ipblr_jax/train.py"

FunctionNames
1 "_normal"
2 "thompson_sample"
3 "chunk.<locals>.block"

FileLocations
1 {file_name_id=1 function_name_id=1 line=10 end_line=10 column=0 end_column=1}
2 {file_name_id=2 function_name_id=2 line=30 end_line=30 column=0 end_column=1}
3 {file_name_id=3 function_name_id=3 line=50 end_line=50 column=0 end_column=1}

StackFrames
1 {file_location_id=3 parent_frame_id=1}
2 {file_location_id=2 parent_frame_id=1}
3 {file_location_id=1 parent_frame_id=2}

"""
ENTRY = [
    "ENTRY %main {",
    "  %draw = f32[2,256]{1,0} fusion(%a, %b), kind=kLoop, calls=%f, "
    'metadata={op_name="jit(chunk)/normal" stack_frame_id=3}',
    "  %grad = f32[64,50]{1,0} dot(%c, %d), "
    'metadata={op_name="jit(chunk)/transpose(jvp(dense))/dot_general" '
    "stack_frame_id=1}",
    "  %loop = (s32[], f32[2]{0}) while(%t), condition=%cond, body=%body",
    "  ROOT %copy.3 = f32[1,100000]{1,0} copy(%x)",
    "}",
]
HLO = TABLES + "\n".join(ENTRY) + "\n"


def test_ops_are_named_by_their_innermost_own_frame():
    sources = profile.hlo_sources(HLO)
    # jax's random.py is not ours: the frame above it, thompson_sample, names the op
    assert sources["draw"] == ("fusion", "blr_posterior.py:thompson_sample")
    assert sources["grad"] == ("dot", "train.py:block (backward)")
    assert sources["loop"][0] == "while"  # a tuple type skipped whole
    assert sources["copy.3"] == ("copy", "(no source: copy f32[1,100000])")
    assert "while" in profile.CONTAINERS

"""URScript framing, parsing and interpretation (ur3dq.mock.script)."""

import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ur3dq.mock.machine import KNOWN_FUNCTIONS
from ur3dq.mock.script import Framer, Interpreter, OversizedProgram, Pose, ScriptError, parse

URX_MOVELS = (
    "def myProg():\n"
    "movel(p[0.1,-0.3,0.4,0.0,3.14,0.0], a=0.01, v=0.01, r=0.01)\n"
    "movel(p[0.2,-0.3,0.4,0.0,3.14,0.0], a=0.01, v=0.01, r=0.01)\n"
    "movel(p[0.2,-0.2,0.4,0.0,3.14,0.0], a=0.01, v=0.01, r=0)\n"
    "end\n"
)
STREAM = (
    b"movej([0.0,-1.5708,0.0,-1.5708,0.0,0.0], a=0.1, v=0.05, r=0)\n"
    + URX_MOVELS.encode()
    + b"stopj(1.5)\n"
    b"def p2():\n  if True:\n    textmsg(\"a\")\n  elif False:\n    textmsg(\"b\")\n  else:\n    textmsg(\"c\")\n  end\n"
    b"  while False:\n    sleep(1)\n  end\nend\n"
    b"set_digital_out(2, True)\n"
)
EXPECTED = [
    "movej([0.0,-1.5708,0.0,-1.5708,0.0,0.0], a=0.1, v=0.05, r=0)",
    URX_MOVELS[:-1],
    "stopj(1.5)",
    "def p2():\n  if True:\n    textmsg(\"a\")\n  elif False:\n    textmsg(\"b\")\n  else:\n    textmsg(\"c\")\n  end\n"
    "  while False:\n    sleep(1)\n  end\nend",
    "set_digital_out(2, True)",
]


# ---------------------------------------------------------------------------
# framing
def test_framer_coalesced_read_gives_every_program_in_order():
    assert Framer().feed(STREAM) == EXPECTED


def test_framer_split_at_every_byte_position_gives_the_same_programs():
    for cut in range(1, len(STREAM)):
        f = Framer()
        out = f.feed(STREAM[:cut]) + f.feed(STREAM[cut:])
        assert out == EXPECTED, cut


def test_framer_one_byte_at_a_time():
    f = Framer()
    out = []
    for i in range(len(STREAM)):
        out += f.feed(STREAM[i:i + 1])
    assert out == EXPECTED
    assert f.buffered == 0


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(min_value=1, max_value=len(STREAM) - 1), max_size=12))
def test_framer_random_splits(cuts):
    cuts = sorted(set(cuts))
    f = Framer()
    out = []
    prev = 0
    for c in cuts + [len(STREAM)]:
        out += f.feed(STREAM[prev:c])
        prev = c
    assert out == EXPECTED


def test_framer_needs_the_final_newline():
    f = Framer()
    assert f.feed(b"movej([0,0,0,0,0,0])") == []
    assert f.buffered == len(b"movej([0,0,0,0,0,0])")
    assert f.feed(b"\n") == ["movej([0,0,0,0,0,0])"]
    assert f.feed(b"def a():\nsleep(1)\nend") == []
    assert f.feed(b"\n") == ["def a():\nsleep(1)\nend"]


def test_framer_counts_blocks_not_indentation_and_ignores_comments():
    text = (b"def prog():\n"
            b"# end  (a comment is not an end)\n"
            b"x = 1 # def in a comment\n"
            b"textmsg(\"end # not a comment\")\n"
            b"while x < 3:\n"
            b"if x == 2:\n"
            b"textmsg(x)\n"
            b"end\n"
            b"x = x + 1\n"
            b"end\n"
            b"end\n"
            b"textmsg(\"after\")\n")
    out = Framer().feed(text)
    assert len(out) == 2
    assert out[0].startswith("def prog():") and out[0].endswith("end\nend")
    assert out[1] == 'textmsg("after")'


def test_framer_crlf_tabs_blank_lines_and_sec():
    out = Framer().feed(b"\r\n   \nsec s():\r\n\tset_standard_digital_out(1, True)\r\nend\r\n\n")
    assert out == ["sec s():\n\tset_standard_digital_out(1, True)\nend"]


def test_framer_non_utf8_is_replaced_not_raised():
    out = Framer().feed(b"textmsg(\"\xff\xfe\")\n")
    assert out == ['textmsg("\ufffd\ufffd")']


def test_framer_one_megabyte_script_is_framed_quickly():
    body = b"".join(b"textmsg(\"line %d\")\n" % i for i in range(60000))
    script = b"def big():\n" + body + b"end\n"
    assert len(script) > 1_000_000
    f = Framer()
    start = time.perf_counter()
    out = []
    for i in range(0, len(script), 1024):
        out += f.feed(script[i:i + 1024])
    elapsed = time.perf_counter() - start
    assert len(out) == 1 and out[0].count("\n") == 60001
    assert elapsed < 5.0


def test_framer_drops_an_oversized_program_and_resynchronises():
    f = Framer(max_bytes=200)
    long_prog = b"def big():\n" + b"".join(b"textmsg(%d)\n" % i for i in range(100)) + b"if True:\nsleep(1)\nend\nend\n"
    out = f.feed(long_prog + b"textmsg(\"next\")\n")
    assert len(out) == 2
    assert isinstance(out[0], OversizedProgram) and "too long" in out[0]
    assert out[1] == 'textmsg("next")'           # the body was not executed line by line
    assert f.errors and f.buffered == 0


def test_framer_drops_an_unterminated_giant_line():
    f = Framer(max_bytes=1000)
    out = []
    for _ in range(20):
        out += f.feed(b"x" * 512)
    assert f.buffered <= 1000
    out += f.feed(b"yyy\ntextmsg(\"ok\")\n")
    assert isinstance(out[0], OversizedProgram)
    assert out[1:] == ['textmsg("ok")']


def test_oversized_program_parses_as_an_error():
    with pytest.raises(ScriptError) as info:
        parse(OversizedProgram("1: script too long (x); dropped"))
    assert info.value.line == 1 and "too long" in str(info.value)


# ---------------------------------------------------------------------------
# parsing
URX_STRINGS = [
    "movej([0.1,-1.5708,0.0,-1.5708,0.0,0.0], a=0.1, v=0.05, r=0)",
    "movel(p[0.1,-0.2,0.3,0.0,3.14,-0.0], a=0.01, v=0.01, r=0)",
    "movep(p[0.1,-0.2,0.3,0.0,3.14,0.0], a=0.01, v=0.01, r=0)",
    "movec(p[0.1, -0.2, 0.3, 0.0, 3.14, 0.0], p[0.2, -0.2, 0.3, 0.0, 3.14, 0.0], a=0.01, v=0.01, r=0)",
    "speedj([0.1,0,0,0,0,1e-05], a=0.5, t_min=0.2)",
    "speedl([0.01,0,0,0,0,0.01], a=0.5, t_min=0.1)",
    "stopj(1.5)",
    "stopl(0.5)",
    "set_tcp(p[0.0, 0.0, 0.1, 0.0, 0.0, 0.0])",
    "set_payload(1.5, (0,0,0.05))",
    "set_payload(1.5)",
    "set_gravity([0.0, 0.0, 9.82])",
    "textmsg(\"hello\")",
    "digital_out[2]=True",
    "set_analog_out(1, 0.5)",
    "set_tool_voltage(24)",
    "set sim",
    "set real",
    "def myProg():\n\tfreedrive_mode()\n\tsleep(60)\nend",
    URX_MOVELS[:-1],
]


@pytest.mark.parametrize("text", URX_STRINGS)
def test_every_string_urx_sends_parses_with_the_supported_functions(text):
    prog = parse(text, KNOWN_FUNCTIONS)
    assert prog.body


def test_parse_details():
    prog = parse("movej([1, -0.0, 1e-05, .5, 2., -3], a=1.4, v=1.05, t=0, r=0)")
    call = prog.body[0].call
    assert call.name == "movej" and set(call.kwargs) == {"a", "v", "t", "r"}
    values = [item.value for item in call.args[0].items]
    assert values == [1, -0.0, 1e-05, 0.5, 2.0, -3]
    prog = parse("def x():\n  sleep(1)\nend")
    assert (prog.kind, prog.name) == ("def", "x")
    assert parse("sec s():\nend").is_secondary


@pytest.mark.parametrize("text, line, fragment", [
    ("movej([0,0,0,0,0,0], a=1 v=1)", 1, "expected ')'"),
    ("movej([0,0,0,0,0,0]", 1, "expected"),
    ("def p():\nsleep(1)\nmovej([0,0,0,0,0,0]\nend", 3, "'movej(' is not closed"),
    ("def p():\nx = [1,\n2\nend", 2, "'[' is not closed"),
    ("def p():\nsleep(1)\n", 3, "missing 'end'"),
    ("def p():\nsleep(1)\nfoo(2)\nend", 3, "unknown function 'foo'"),
    ("servoj([0,0,0,0,0,0])", 1, "unknown function 'servoj'"),
    ("movel(p[1,2,3])", 1, "a pose needs 6 numbers"),
    ("x = = 2", 1, "unexpected"),
    ("end", 1, "unexpected 'end'"),
    ("if True:\nsleep(1)", 2, "missing 'end'"),
    ("textmsg(\"a\", s2=\"b\", s2=\"c\")", 1, "given twice"),
    ("def p():\nthread t():\nend\nend", 2, "not supported"),
    ("movej(@)", 1, "unexpected character"),
    ("def p():\nsleep(1)\nend\nsleep(2)", 4, "after the end of the program"),
])
def test_syntax_errors_name_the_line(text, line, fragment):
    with pytest.raises(ScriptError) as info:
        parse(text, KNOWN_FUNCTIONS)
    assert info.value.line == line
    assert fragment in str(info.value)
    assert str(info.value).startswith(f"{line}: ")


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=80))
def test_parse_never_raises_anything_but_script_error(text):
    try:
        parse(text, KNOWN_FUNCTIONS)
    except ScriptError as exc:
        assert exc.line >= 1


# ---------------------------------------------------------------------------
# interpreter
def run(text, **functions):
    out = []
    fns = {"textmsg": lambda args, kw, line: out.append(args[0] if len(args) == 1 else tuple(args))}
    fns.update(functions)
    interp = Interpreter(parse(text), fns, index_setters={"digital_out": lambda i, v, line: out.append(("do", i, v))})
    yields = list(interp.run())
    return out, yields, interp


def test_expressions_and_precedence():
    out, _, _ = run("textmsg(1 + 2 * 3 - 4 / 2)\ntextmsg(-2 * -3)\ntextmsg(not 1 < 2 or 3 >= 3 and True)\n"
                    "textmsg(7 % 3)\ntextmsg((1 + 2) * 3)\ntextmsg(\"a\" + \"b\")\ntextmsg([1, 2][1])\n"
                    "textmsg(p[1, 2, 3, 4, 5, 6][5])")
    assert out == [5.0, 6, True, 1.0, 9, "ab", 2, 6.0]


def test_control_flow():
    text = ("def p():\n  x = 0\n  s = 0\n  while True:\n    x = x + 1\n    if x > 5:\n      break\n"
            "    elif x == 2:\n      continue\n    else:\n      s = s + x\n    end\n  end\n  textmsg(s)\n"
            "  if s == 13:\n    textmsg(\"ok\")\n    return\n  end\n  textmsg(\"not reached\")\nend")
    out, _, _ = run(text)
    assert out == [13, "ok"]


def test_halt_stops_the_program():
    out, _, _ = run("def p():\ntextmsg(1)\nhalt\ntextmsg(2)\nend")
    assert out == [1]


def test_lists_and_index_assignment_and_legacy_digital_out():
    out, _, interp = run("q = [1, 2, 3]\nq[1] = 5\ntextmsg(q)\ndigital_out[3] = True\nglobal g = (1,2,3)\nlocal l = 2")
    assert out == [[1, 5, 3], ("do", 3, True)]
    assert interp.variables["g"] == [1, 2, 3] and interp.variables["l"] == 2


def test_pose_literal_is_a_pose():
    out, _, _ = run("x = p[0.1, 0, 0, 0, 0, 0]\ntextmsg(x)")
    assert isinstance(out[0], Pose) and out[0] == (0.1, 0.0, 0.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize("text, fragment", [
    ("textmsg(y)", "variable 'y' is not defined"),
    ("x = 1 / 0", "division by zero"),
    ("x = [1, 2]\nx[5] = 1", "out of range"),
    ("if \"a\":\nend", "expected a boolean"),
    ("x = \"a\" * 2", "cannot apply"),
])
def test_runtime_errors(text, fragment):
    with pytest.raises(ScriptError) as info:
        run(text)
    assert fragment in str(info.value)


def test_infinite_loop_is_detected():
    interp = Interpreter(parse("while True:\nx = 1\nend"), {}, max_steps=1000)
    with pytest.raises(ScriptError) as info:
        list(interp.run())
    assert "infinite loop" in str(info.value)


def test_generator_functions_yield_through_and_return_values():
    def wait(args, kw, line):
        yield args[0]
        return args[0] * 2

    out, yields, _ = run("def p():\nx = wait(1.5)\ntextmsg(x)\nwait(3)\nend", wait=wait)
    assert yields == [1.5, 3] and out == [3.0]


def test_consecutive_blended_moves_are_chained():
    chains = []

    def chain(calls, line):
        chains.append([(c[0], c[1][0]) for c in calls])

    def radius(name, args, kwargs, line):
        return kwargs.get("r", 0)

    text = ("def p():\nmovej([1], r=0.1)\nmovej([2], r=0.1)\nmovej([3], r=0)\nmovej([4], r=0.1)\n"
            "textmsg(\"x\")\nmovej([5], r=0.1)\nend")
    interp = Interpreter(parse(text), {"textmsg": lambda a, k, l: None}, chain=chain, blend_radius=radius,
                         blendable=("movej",))
    list(interp.run())
    assert chains == [[("movej", [1]), ("movej", [2]), ("movej", [3])], [("movej", [4])], [("movej", [5])]]

"""URScript for the mock controller: framing, parsing and a small interpreter.

Three jobs, in the order bytes meet them:

1. :class:`Framer` cuts the byte stream of one connection (ports 30001,
   30002, 30003) into programs, as the protocol reference §13.1 says:

   - lines end in ``"\\n"`` (a trailing ``"\\r"`` is dropped); a program is
     complete only when its final newline has arrived, however the bytes
     were split or coalesced by TCP;
   - ``def name():`` / ``sec name():`` start a program that ends at the
     matching ``end``, found by counting block openers (``def``, ``sec``,
     ``thread``, ``if``, ``while``, ``for``; ``elif``/``else`` open nothing)
     against ``end`` - *not* by indentation, because urx 0.11.0 sends
     unindented bodies;
   - any other non-blank line is a program by itself;
   - bytes are decoded as UTF-8 with ``errors="replace"`` (a broken byte
     becomes U+FFFD and then a syntax error, never an exception);
   - memory is bounded: a program (or an unterminated line) longer than
     ``max_bytes`` (4 MiB) is dropped; the rest of it is skipped up to its
     ``end`` (or newline), and ``feed`` returns an :class:`OversizedProgram`
     in its place - a ``str`` whose text is the error, which
     :meth:`ur3dq.mock.machine.Machine.submit` reports as a runtime
     exception.  The same error is appended to :attr:`Framer.errors`.

   Programs are returned without their final newline.

2. :func:`parse` turns one program into a :class:`Program` (a tiny AST),
   raising :class:`ScriptError` with the 1-based line number within the
   program.  Supported syntax (everything else is a syntax error):

   - the program forms: ``def name():`` / ``sec name():`` ... ``end``, or a
     single statement;
   - statements: calls ``f(a, b, k=v)``; assignments ``x = e``,
     ``global x = e``, ``local x = e``, ``x[i] = e`` (including urx's legacy
     ``digital_out[n]=True``); ``if``/``elif``/``else``/``end``;
     ``while``/``end`` with ``break``/``continue``; ``return``; ``halt``;
     ``#`` comments; PolyScope's ``$ 1 "..."`` markers (ignored);
   - expressions: numbers (``1``, ``-0.0``, ``1e-05``, ``.5``), ``True``,
     ``False``, strings in ``"`` or ``'``, lists ``[..]``, poses ``p[..]``,
     urx's tuples ``(x,y,z)`` (read as lists), names, indexing, calls,
     unary ``-``/``+``/``not``, ``* / %``, ``+ -``, comparisons, ``and``,
     ``or`` (usual precedence);
   - urx's ``set sim`` / ``set real`` lines (not URScript) parse as a
     no-op statement.

   Every function called must be known (``known_functions``), so a program
   with an unsupported function fails *before* anything runs, like the
   controller's compiler.

3. :class:`Interpreter` runs a :class:`Program` as a Python generator.  The
   functions it calls (the machine's built-ins) may be generators too; what
   they yield (virtual wake-up times) is passed straight up, so the whole
   program is a coroutine that :class:`~ur3dq.mock.machine.Machine` resumes
   in virtual time.  Consecutive move statements in one block whose blend
   radius is > 0 are handed over together (``chain``) so that they can be
   blended; their arguments are evaluated when the chain starts.  A program
   that executes :data:`MAX_STEPS` statements without yielding is stopped
   with "infinite loop" (the controller does the same to loops that never
   wait).  With ``pause_every`` it also yields ``None`` now and then: a
   pause in zero virtual time, so a host can interleave other work.

Units: whatever URScript says (metres, radians, seconds); this module does
not interpret numbers.
"""

from __future__ import annotations

import inspect
import math
import re
from dataclasses import dataclass, field

__all__ = [
    "Framer",
    "OversizedProgram",
    "ScriptError",
    "Program",
    "Pose",
    "parse",
    "Interpreter",
    "format_value",
    "MAX_PROGRAM_BYTES",
    "MAX_STEPS",
]

#: Largest program (or unterminated line) the framer buffers, bytes.
MAX_PROGRAM_BYTES = 4 * 1024 * 1024
#: Statements a program may execute without yielding (waiting) before it is stopped.
MAX_STEPS = 200_000

_OPENERS = frozenset({"def", "sec", "thread", "if", "while", "for"})
_FIRST_WORD = re.compile(r"\s*([A-Za-z_]\w*)")
_PROGRAM_START = re.compile(r"\s*(def|sec)\b")


class ScriptError(Exception):
    """A URScript compile or runtime error at a line of the program.

    ``str(error)`` is ``"<line>: <what>"``, the text the mock reports in a
    runtime-exception robot message.

    >>> str(ScriptError(3, "unknown function 'foo'"))
    "3: unknown function 'foo'"
    """

    def __init__(self, line, what):
        self.line = int(line)
        self.what = str(what)
        super().__init__(f"{self.line}: {self.what}")


class OversizedProgram(str):
    """What :meth:`Framer.feed` returns in place of a program that was too long.

    A ``str`` (so it can be logged and recorded like a program) whose text is
    the error ``"1: script too long (... bytes; the limit is ... bytes); dropped"``.
    """


class Framer:
    """Split one connection's byte stream into URScript programs.

    Parameters
    ----------
    max_bytes : int
        Largest program or unterminated line buffered (default 4 MiB).

    Examples
    --------
    >>> f = Framer()
    >>> f.feed(b"movej([0,0,0,0,0,0], a=1, v=1)\\ndef myProg():\\nmovel(p[0,0,0,0,0,0])\\n")
    ['movej([0,0,0,0,0,0], a=1, v=1)']
    >>> f.feed(b"en")
    []
    >>> f.feed(b"d\\n")
    ['def myProg():\\nmovel(p[0,0,0,0,0,0])\\nend']
    """

    def __init__(self, max_bytes=MAX_PROGRAM_BYTES):
        self.max_bytes = int(max_bytes)
        self.errors: list[str] = []
        self._partial = bytearray()     # bytes of an unterminated line
        self._skip_line = False         # dropping an over-long line up to its newline
        self._lines: list[str] = []     # lines of the def/sec program being collected
        self._size = 0                  # bytes in self._lines
        self._depth = 0                 # open blocks of that program
        self._dropping = False          # the program being collected was too long

    @property
    def buffered(self):
        """Bytes currently held (unterminated line plus an unfinished program)."""
        return len(self._partial) + self._size

    def feed(self, data):
        """Add received bytes; return the programs they complete, in order."""
        out: list[str] = []
        data = bytes(data)
        cut = data.rfind(b"\n")
        if cut < 0:
            self._append_partial(data, out)
            return out
        head, tail = data[:cut], data[cut + 1:]
        if self._skip_line:
            first, sep, rest = head.partition(b"\n")
            self._skip_line = False
            self._partial.clear()
            head = rest if sep else b""
            skip_first = True
        else:
            skip_first = False
        complete = bytes(self._partial) + head
        self._partial.clear()
        if not (skip_first and not complete):
            for raw in complete.split(b"\n"):
                self._line(raw, out)
        self._append_partial(tail, out)
        return out

    # -- internals ---------------------------------------------------------

    def _append_partial(self, data, out):
        if self._skip_line:
            return
        self._partial += data
        if len(self._partial) + self._size > self.max_bytes:
            self._partial.clear()
            self._skip_line = True
            if self._depth > 0:
                # the line belongs to a program: the whole program goes
                self._start_dropping()
            else:
                self._error(out, "a line longer than the limit arrived without a newline")

    def _start_dropping(self):
        self._dropping = True
        self._lines = []
        self._size = 0

    def _error(self, out, why):
        message = OversizedProgram(f"1: script too long ({why}; the limit is {self.max_bytes} bytes); dropped")
        self.errors.append(str(message))
        out.append(message)

    def _line(self, raw, out):
        text = raw.decode("utf-8", errors="replace")
        if text.endswith("\r"):
            text = text[:-1]
        code = _strip_comment(text)
        word = _FIRST_WORD.match(code)
        word = word.group(1) if word else ""
        if self._depth == 0:
            if _PROGRAM_START.match(code):
                self._depth = 1
                self._lines = [text]
                self._size = len(raw) + 1
                self._dropping = False
                return
            if code.strip():
                out.append(text)
            return
        # inside a def/sec program
        if word in _OPENERS:
            self._depth += 1
        elif word == "end":
            self._depth -= 1
        if not self._dropping:
            self._lines.append(text)
            self._size += len(raw) + 1
            if self._size > self.max_bytes:
                self._start_dropping()
        if self._depth == 0:
            if self._dropping:
                self._dropping = False
                self._error(out, "a program longer than the limit")
            else:
                out.append("\n".join(self._lines))
            self._lines = []
            self._size = 0


def _strip_comment(line):
    """The line without its ``#`` comment (string literals respected)."""
    if "#" not in line:
        return line
    quote = None
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "\"'":
            quote = ch
        elif ch == "#":
            return line[:i]
    return line


# ---------------------------------------------------------------------------
# values
# ---------------------------------------------------------------------------

class Pose(tuple):
    """A URScript pose ``p[x, y, z, rx, ry, rz]`` (m, rad): a tuple of 6 floats.

    >>> Pose([0.1, 0, 0, 0, 0, 0])
    p[0.1, 0.0, 0.0, 0.0, 0.0, 0.0]
    """

    def __new__(cls, values):
        return super().__new__(cls, (float(v) for v in values))

    def __repr__(self):
        return "p[" + ", ".join(repr(v) for v in self) + "]"


def format_value(value):
    """URScript-like text of a value (used by ``textmsg``).

    >>> format_value(1.5), format_value(True), format_value([1, 2.0]), format_value("hi")
    ('1.5', 'True', '[1, 2.0]', 'hi')
    """
    if isinstance(value, str):
        return value
    if isinstance(value, Pose):
        return "p[" + ", ".join(format_value(v) for v in value) + "]"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(format_value(v) for v in value) + "]"
    return str(value)


# ---------------------------------------------------------------------------
# tokens
# ---------------------------------------------------------------------------

_TOKEN = re.compile(
    r"""
    (?P<ws>[ \t\f\v]+)
  | (?P<nl>\r?\n)
  | (?P<comment>\#[^\n]*)
  | (?P<num>(?:\d+\.\d*|\.\d+|\d+)(?:[eE][+-]?\d+)?)
  | (?P<str>"[^"\n]*"|'[^'\n]*')
  | (?P<name>[A-Za-z_]\w*)
  | (?P<op>==|!=|<=|>=|[-+*/%()\[\],=:<>])
    """,
    re.VERBOSE,
)

_KEYWORDS = frozenset(
    {"def", "sec", "thread", "if", "elif", "else", "while", "for", "end", "return", "global", "local",
     "and", "or", "not", "True", "False", "halt", "break", "continue", "run", "join", "kill"}
)


def _show(text, limit=40):
    """``repr`` of a token, shortened for messages.

    >>> _show("x" * 100)
    "'xxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxx…'"
    """
    return repr(text if len(text) <= limit else text[:limit - 2] + "…")


@dataclass
class _Tok:
    kind: str   # num, str, name, op, nl, eof
    text: str
    line: int


def _tokenize(text):
    toks = []
    line = 1
    depth = 0
    pos = 0
    n = len(text)
    at_line_start = True
    while pos < n:
        if at_line_start:
            # PolyScope step markers: a line whose first non-blank character is "$"
            m = re.compile(r"[ \t]*\$[^\n]*").match(text, pos)
            if m and m.end() > pos:
                pos = m.end()
                continue
        m = _TOKEN.match(text, pos)
        if not m:
            ch = text[pos]
            raise ScriptError(line, f"syntax error: unexpected character {ch!r}")
        kind = m.lastgroup
        value = m.group()
        pos = m.end()
        if kind == "nl":
            if depth == 0 and toks and toks[-1].kind != "nl":
                toks.append(_Tok("nl", "\n", line))
            line += 1
            at_line_start = True
            continue
        at_line_start = False
        if kind in ("ws", "comment"):
            continue
        if kind == "op":
            if value in "([":
                depth += 1
            elif value in ")]":
                depth = max(0, depth - 1)
        toks.append(_Tok(kind, value, line))
    if toks and toks[-1].kind != "nl":
        toks.append(_Tok("nl", "\n", line))
    toks.append(_Tok("eof", "", line))
    return toks


# ---------------------------------------------------------------------------
# the tree
# ---------------------------------------------------------------------------

@dataclass
class Num:
    value: float
    line: int


@dataclass
class Str:
    value: str
    line: int


@dataclass
class Name:
    id: str
    line: int


@dataclass
class ListExpr:
    items: list
    pose: bool
    line: int


@dataclass
class Unary:
    op: str
    operand: object
    line: int


@dataclass
class Binary:
    op: str
    left: object
    right: object
    line: int


@dataclass
class Index:
    target: object
    index: object
    line: int


@dataclass
class Call:
    name: str
    args: list
    kwargs: dict
    line: int


@dataclass
class ExprStmt:
    call: Call
    line: int


@dataclass
class Assign:
    name: str
    index: object   # None or an expression
    value: object
    line: int


@dataclass
class If:
    branches: list   # [(condition, body)]
    orelse: list
    line: int


@dataclass
class While:
    condition: object
    body: list
    line: int


@dataclass
class Return:
    value: object
    line: int


@dataclass
class Simple:
    what: str   # "halt", "break", "continue", "pass"
    line: int


@dataclass
class Program:
    """A parsed program: ``kind`` is ``"def"``, ``"sec"`` or ``"line"``."""

    kind: str
    name: str
    body: list
    text: str = field(repr=False, default="")

    @property
    def is_secondary(self):
        return self.kind == "sec"


# ---------------------------------------------------------------------------
# parser
# ---------------------------------------------------------------------------

class _Parser:
    def __init__(self, text, known_functions):
        self.toks = _tokenize(text)
        self.i = 0
        self.known = known_functions

    # helpers
    @property
    def tok(self):
        return self.toks[self.i]

    def next(self):
        t = self.toks[self.i]
        self.i += 1
        return t

    def at(self, kind, text=None):
        t = self.tok
        return t.kind == kind and (text is None or t.text == text)

    def at_name(self, word):
        return self.at("name", word)

    def expect(self, kind, text=None, what=None):
        if not self.at(kind, text):
            t = self.tok
            want = what or repr(text or kind)
            got = "end of line" if t.kind == "nl" else "end of program" if t.kind == "eof" else _show(t.text)
            raise ScriptError(t.line, f"syntax error: expected {want}, found {got}")
        return self.next()

    def end_of_statement(self):
        if self.at("eof"):
            return
        self.expect("nl", what="end of line")

    def skip_newlines(self):
        while self.at("nl"):
            self.next()

    # program
    def program(self, text):
        self.skip_newlines()
        if self.at_name("def") or self.at_name("sec"):
            kind = self.next().text
            name = self.expect("name", what="a program name").text
            self.expect("op", "(")
            self.expect("op", ")")
            self.expect("op", ":")
            self.end_of_statement()
            body = self.block({"end"})
            self.expect("name", "end")
            self.end_of_statement()
            self.skip_newlines()
            if not self.at("eof"):
                raise ScriptError(self.tok.line, f"syntax error: {_show(self.tok.text)} after the end of the program")
            return Program(kind, name, body, text)
        body = self.block(set())
        if not self.at("eof"):
            t = self.tok
            raise ScriptError(t.line, f"syntax error: unexpected {_show(t.text)}")
        return Program("line", "", body, text)

    def block(self, terminators):
        body = []
        while True:
            self.skip_newlines()
            t = self.tok
            if t.kind == "eof":
                if terminators:
                    raise ScriptError(t.line, "syntax error: missing 'end'")
                return body
            if t.kind == "name" and t.text in terminators:
                return body
            body.append(self.statement())

    def statement(self):
        t = self.tok
        if t.kind != "name":
            raise ScriptError(t.line, f"syntax error: unexpected {_show(t.text)}")
        word = t.text
        if word == "if":
            return self.if_statement()
        if word == "while":
            self.next()
            cond = self.expression()
            self.expect("op", ":")
            self.end_of_statement()
            body = self.block({"end"})
            self.expect("name", "end")
            self.end_of_statement()
            return While(cond, body, t.line)
        if word in ("halt", "break", "continue"):
            self.next()
            self.end_of_statement()
            return Simple(word, t.line)
        if word == "return":
            self.next()
            value = None if self.at("nl") or self.at("eof") else self.expression()
            self.end_of_statement()
            return Return(value, t.line)
        if word in ("global", "local"):
            self.next()
            return self.assignment_or_call()
        if word == "set" and self.toks[self.i + 1].kind == "name" and self.toks[self.i + 1].text in ("sim", "real"):
            self.next()
            self.next()
            self.end_of_statement()
            return Simple("pass", t.line)
        if word in ("def", "sec", "thread", "for", "run", "join", "kill"):
            raise ScriptError(t.line, f"'{word}' is not supported by the mock controller")
        if word in ("elif", "else", "end"):
            raise ScriptError(t.line, f"syntax error: unexpected {word!r}")
        return self.assignment_or_call()

    def if_statement(self):
        line = self.next().line
        branches = []
        cond = self.expression()
        self.expect("op", ":")
        self.end_of_statement()
        body = self.block({"elif", "else", "end"})
        branches.append((cond, body))
        orelse = []
        while True:
            if self.at_name("elif"):
                self.next()
                cond = self.expression()
                self.expect("op", ":")
                self.end_of_statement()
                branches.append((cond, self.block({"elif", "else", "end"})))
                continue
            if self.at_name("else"):
                self.next()
                self.expect("op", ":")
                self.end_of_statement()
                orelse = self.block({"end"})
            self.expect("name", "end")
            self.end_of_statement()
            return If(branches, orelse, line)

    def assignment_or_call(self):
        t = self.expect("name", what="a statement")
        if t.text in _KEYWORDS:
            raise ScriptError(t.line, f"syntax error: unexpected {_show(t.text)}")
        if self.at("op", "("):
            call = self.call_rest(t)
            self.end_of_statement()
            return ExprStmt(call, t.line)
        index = None
        if self.at("op", "["):
            self.next()
            index = self.expression()
            self.expect("op", "]")
        if self.at("op", "="):
            self.next()
            value = self.expression()
            self.end_of_statement()
            return Assign(t.text, index, value, t.line)
        found = self.tok
        got = "end of line" if found.kind in ("nl", "eof") else _show(found.text)
        raise ScriptError(t.line, f"syntax error: expected '(' or '=' after {_show(t.text)}, found {got}")

    def call_rest(self, name_tok):
        name = name_tok.text
        if self.known is not None and name not in self.known:
            raise ScriptError(name_tok.line, f"unknown function '{name}' (not supported by the mock controller)")
        self.expect("op", "(")
        args, kwargs = [], {}
        if not self.at("op", ")"):
            while True:
                if self.at("name") and self.toks[self.i + 1].kind == "op" and self.toks[self.i + 1].text == "=":
                    key = self.next().text
                    self.next()
                    if key in kwargs:
                        raise ScriptError(name_tok.line, f"{name}: keyword argument '{key}' given twice")
                    kwargs[key] = self.expression()
                else:
                    if kwargs:
                        raise ScriptError(name_tok.line, f"{name}: positional argument after keyword argument")
                    args.append(self.expression())
                if self.at("op", ","):
                    self.next()
                    continue
                break
        self.expect_close(")", name_tok.line, f"{name}(")
        return Call(name, args, kwargs, name_tok.line)

    def expect_close(self, bracket, open_line, what):
        if not self.at("op", bracket) and self.tok.line != open_line:
            raise ScriptError(open_line, f"syntax error: '{what}' is not closed")
        self.expect("op", bracket)

    # expressions, lowest precedence first
    def expression(self):
        return self.or_expr()

    def or_expr(self):
        left = self.and_expr()
        while self.at_name("or"):
            line = self.next().line
            left = Binary("or", left, self.and_expr(), line)
        return left

    def and_expr(self):
        left = self.not_expr()
        while self.at_name("and"):
            line = self.next().line
            left = Binary("and", left, self.not_expr(), line)
        return left

    def not_expr(self):
        if self.at_name("not"):
            line = self.next().line
            return Unary("not", self.not_expr(), line)
        return self.comparison()

    def comparison(self):
        left = self.additive()
        while self.tok.kind == "op" and self.tok.text in ("==", "!=", "<", ">", "<=", ">="):
            t = self.next()
            left = Binary(t.text, left, self.additive(), t.line)
        return left

    def additive(self):
        left = self.term()
        while self.tok.kind == "op" and self.tok.text in ("+", "-"):
            t = self.next()
            left = Binary(t.text, left, self.term(), t.line)
        return left

    def term(self):
        left = self.unary()
        while self.tok.kind == "op" and self.tok.text in ("*", "/", "%"):
            t = self.next()
            left = Binary(t.text, left, self.unary(), t.line)
        return left

    def unary(self):
        if self.tok.kind == "op" and self.tok.text in ("-", "+"):
            t = self.next()
            operand = self.unary()
            if isinstance(operand, Num):
                return Num(-operand.value if t.text == "-" else operand.value, t.line)
            return Unary(t.text, operand, t.line)
        return self.postfix()

    def postfix(self):
        expr = self.atom()
        while self.at("op", "["):
            line = self.next().line
            index = self.expression()
            self.expect("op", "]")
            expr = Index(expr, index, line)
        return expr

    def atom(self):
        t = self.tok
        if t.kind == "num":
            self.next()
            text = t.text
            value = float(text) if any(c in text for c in ".eE") else int(text)
            return Num(value, t.line)
        if t.kind == "str":
            self.next()
            return Str(t.text[1:-1], t.line)
        if t.kind == "name":
            if t.text == "True" or t.text == "False":
                self.next()
                return Num(t.text == "True", t.line)
            if t.text == "p" and self.toks[self.i + 1].kind == "op" and self.toks[self.i + 1].text == "[":
                self.next()
                return self.list_rest(pose=True)
            if t.text in _KEYWORDS:
                raise ScriptError(t.line, f"syntax error: unexpected {_show(t.text)}")
            self.next()
            if self.at("op", "("):
                return self.call_rest(t)
            return Name(t.text, t.line)
        if t.kind == "op" and t.text == "[":
            return self.list_rest(pose=False)
        if t.kind == "op" and t.text == "(":
            line = self.next().line
            first = self.expression()
            if self.at("op", ","):
                items = [first]
                while self.at("op", ","):
                    self.next()
                    if self.at("op", ")"):
                        break
                    items.append(self.expression())
                self.expect("op", ")")
                return ListExpr(items, False, line)
            self.expect("op", ")")
            return first
        got = "end of line" if t.kind in ("nl", "eof") else _show(t.text)
        raise ScriptError(t.line, f"syntax error: unexpected {got}")

    def list_rest(self, pose):
        line = self.expect("op", "[").line
        items = []
        if not self.at("op", "]"):
            while True:
                items.append(self.expression())
                if self.at("op", ","):
                    self.next()
                    continue
                break
        self.expect_close("]", line, "p[" if pose else "[")
        if pose and len(items) != 6:
            raise ScriptError(line, f"a pose needs 6 numbers, got {len(items)}")
        return ListExpr(items, pose, line)


def parse(text, known_functions=None):
    """Parse one program (as returned by :class:`Framer`) into a :class:`Program`.

    Parameters
    ----------
    text : str
        The program.
    known_functions : collection of str, optional
        Names a call may use; any other name is a :class:`ScriptError`.
        ``None`` accepts every name.

    Examples
    --------
    >>> prog = parse("def myProg():\\nmovel(p[0.1,0,0.2,0,3.14,0], a=0.01, v=0.01, r=0)\\nend")
    >>> prog.kind, prog.name, prog.body[0].call.name, prog.body[0].call.kwargs["a"].value
    ('def', 'myProg', 'movel', 0.01)
    >>> try:
    ...     parse("movej([0,0,0,0,0,0], a=1.4 v=1.05)")
    ... except ScriptError as error:
    ...     print(error)
    1: syntax error: expected ')', found 'v'
    """
    if isinstance(text, OversizedProgram):
        raise ScriptError(1, str(text).split(": ", 1)[1])
    return _Parser(text, known_functions).program(text)


# ---------------------------------------------------------------------------
# interpreter
# ---------------------------------------------------------------------------

class _Break(Exception):
    pass


class _Continue(Exception):
    pass


class _Return(Exception):
    pass


class _Halt(Exception):
    pass


_BINARY = {
    "+": lambda a, b: a + b,
    "-": lambda a, b: a - b,
    "*": lambda a, b: a * b,
    "/": lambda a, b: a / b,
    "%": lambda a, b: math.fmod(a, b),
    "==": lambda a, b: a == b,
    "!=": lambda a, b: a != b,
    "<": lambda a, b: a < b,
    ">": lambda a, b: a > b,
    "<=": lambda a, b: a <= b,
    ">=": lambda a, b: a >= b,
}


class Interpreter:
    """Run a :class:`Program` as a generator of virtual wake-up times.

    Parameters
    ----------
    program : Program
    functions : dict[str, callable]
        Built-ins ``f(args: list, kwargs: dict, line: int)``; a built-in may
        return a value or a generator (which is delegated to with
        ``yield from``; its return value is the call's value).
    index_setters : dict[str, callable], optional
        ``name -> f(index, value, line)`` for pseudo-arrays such as urx's
        ``digital_out[n] = True``.
    chain : callable, optional
        ``chain(calls, line)`` with ``calls`` a list of ``(name, args,
        kwargs, line)``: runs consecutive blended moves (may be a generator).
    blend_radius : callable, optional
        ``blend_radius(name, args, kwargs, line) -> float`` for the names in
        ``blendable``.
    blendable : collection of str
        Move functions that may be blended with the following move.
    max_steps : int
        Statements allowed without a yield.
    pause_every : int
        If > 0, yield ``None`` (a pause that does not advance virtual time)
        every that many statements, so that a long computation never holds
        its host's lock for long.

    Examples
    --------
    >>> out = []
    >>> prog = parse("x = 2\\nwhile x > 0:\\n  textmsg(x)\\n  x = x - 1\\nend")
    >>> run = Interpreter(prog, {"textmsg": lambda args, kw, line: out.append(args[0])}).run()
    >>> list(run), out
    ([], [2, 1])
    """

    def __init__(self, program, functions, index_setters=None, chain=None, blend_radius=None,
                 blendable=(), max_steps=MAX_STEPS, pause_every=0):
        self.program = program
        self.functions = functions
        self.index_setters = index_setters or {}
        self.chain = chain
        self.blend_radius = blend_radius
        self.blendable = frozenset(blendable)
        self.max_steps = max_steps
        self.pause_every = int(pause_every)
        self.variables: dict = {}
        self._steps = 0

    def run(self):
        """The program as a generator; raises :class:`ScriptError` on a runtime error."""
        try:
            yield from self._block(self.program.body)
        except (_Return, _Halt):
            return
        except (_Break, _Continue) as exc:  # pragma: no cover - parser keeps them inside loops? no: report
            raise ScriptError(getattr(exc, "line", 1), "break/continue outside a loop") from None

    # statements
    def _step(self, line):
        self._steps += 1
        if self._steps > self.max_steps:
            raise ScriptError(line, f"infinite loop detected (the program ran {self.max_steps} statements without waiting)")

    def _block(self, body):
        i = 0
        n = len(body)
        while i < n:
            stmt = body[i]
            self._step(stmt.line)
            if self.pause_every and self._steps % self.pause_every == 0:
                yield None          # a pause in zero virtual time: lets the host release its lock
            if isinstance(stmt, ExprStmt) and stmt.call.name in self.blendable and self.chain is not None:
                consumed = yield from self._moves(body, i)
                i += consumed
                continue
            yield from self._statement(stmt)
            i += 1

    def _moves(self, body, i):
        """Run the move at ``body[i]`` and the blended moves following it; return how many."""
        calls = []
        j = i
        while True:
            call = body[j].call
            args, kwargs = yield from self._arguments(call)
            calls.append((call.name, args, kwargs, call.line))
            j += 1
            if j >= len(body) or self.blend_radius(call.name, args, kwargs, call.line) <= 0:
                break
            nxt = body[j]
            if not (isinstance(nxt, ExprStmt) and nxt.call.name in self.blendable):
                break
            self._step(nxt.line)
        result = self.chain(calls, calls[0][3])
        if inspect.isgenerator(result):
            yield from result
        self._steps = 0
        return j - i

    def _statement(self, stmt):
        if isinstance(stmt, ExprStmt):
            yield from self._call(stmt.call)
        elif isinstance(stmt, Assign):
            value = yield from self._eval(stmt.value)
            if stmt.index is None:
                self.variables[stmt.name] = value
                return
            index = yield from self._eval(stmt.index)
            if stmt.name in self.index_setters:
                self.index_setters[stmt.name](index, value, stmt.line)
                return
            target = self.variables.get(stmt.name)
            if not isinstance(target, list):
                raise ScriptError(stmt.line, f"'{stmt.name}' is not a list")
            target[self._int_index(index, len(target), stmt.line)] = value
        elif isinstance(stmt, If):
            for cond, body in stmt.branches:
                value = yield from self._eval(cond)
                if self._truth(value, stmt.line):
                    yield from self._block(body)
                    return
            yield from self._block(stmt.orelse)
        elif isinstance(stmt, While):
            while True:
                value = yield from self._eval(stmt.condition)
                if not self._truth(value, stmt.line):
                    return
                try:
                    yield from self._block(stmt.body)
                except _Break:
                    return
                except _Continue:
                    continue
        elif isinstance(stmt, Return):
            if stmt.value is not None:
                yield from self._eval(stmt.value)
            raise _Return()
        elif isinstance(stmt, Simple):
            if stmt.what == "halt":
                raise _Halt()
            if stmt.what == "break":
                raise _Break()
            if stmt.what == "continue":
                raise _Continue()
        else:  # pragma: no cover - the parser makes nothing else
            raise ScriptError(stmt.line, f"cannot execute {type(stmt).__name__}")

    # expressions
    def _arguments(self, call):
        args = []
        for a in call.args:
            args.append((yield from self._eval(a)))
        kwargs = {}
        for k, v in call.kwargs.items():
            kwargs[k] = yield from self._eval(v)
        return args, kwargs

    def _call(self, call):
        fn = self.functions.get(call.name)
        if fn is None:
            raise ScriptError(call.line, f"unknown function '{call.name}' (not supported by the mock controller)")
        args, kwargs = yield from self._arguments(call)
        result = fn(args, kwargs, call.line)
        if inspect.isgenerator(result):
            result = yield from result
            self._steps = 0
        return result

    def _eval(self, e):
        if isinstance(e, Num):
            return e.value
        if isinstance(e, Str):
            return e.value
        if isinstance(e, Name):
            try:
                return self.variables[e.id]
            except KeyError:
                raise ScriptError(e.line, f"variable '{e.id}' is not defined") from None
        if isinstance(e, ListExpr):
            items = []
            for item in e.items:
                items.append((yield from self._eval(item)))
            if e.pose:
                for v in items:
                    if not _is_number(v):
                        raise ScriptError(e.line, f"a pose needs numbers, got {format_value(v)}")
                return Pose(items)
            return items
        if isinstance(e, Unary):
            v = yield from self._eval(e.operand)
            if e.op == "not":
                return not self._truth(v, e.line)
            if not _is_number(v):
                raise ScriptError(e.line, f"cannot apply '{e.op}' to {format_value(v)}")
            return -v if e.op == "-" else +v
        if isinstance(e, Binary):
            left = yield from self._eval(e.left)
            if e.op == "and":
                if not self._truth(left, e.line):
                    return False
                return self._truth((yield from self._eval(e.right)), e.line)
            if e.op == "or":
                if self._truth(left, e.line):
                    return True
                return self._truth((yield from self._eval(e.right)), e.line)
            right = yield from self._eval(e.right)
            if e.op not in ("==", "!=") and not (_is_number(left) and _is_number(right)):
                if not (e.op == "+" and isinstance(left, str) and isinstance(right, str)):
                    raise ScriptError(e.line, f"cannot apply '{e.op}' to {format_value(left)} and {format_value(right)}")
            try:
                return _BINARY[e.op](left, right)
            except ZeroDivisionError:
                raise ScriptError(e.line, "division by zero") from None
        if isinstance(e, Index):
            target = yield from self._eval(e.target)
            index = yield from self._eval(e.index)
            if not isinstance(target, (list, tuple)):
                raise ScriptError(e.line, f"cannot index {format_value(target)}")
            return target[self._int_index(index, len(target), e.line)]
        if isinstance(e, Call):
            return (yield from self._call(e))
        raise ScriptError(getattr(e, "line", 1), f"cannot evaluate {type(e).__name__}")  # pragma: no cover

    @staticmethod
    def _truth(value, line):
        if isinstance(value, bool):
            return value
        if _is_number(value):
            return value != 0
        raise ScriptError(line, f"expected a boolean, got {format_value(value)}")

    @staticmethod
    def _int_index(index, length, line):
        if not _is_number(index) or int(index) != index:
            raise ScriptError(line, f"index must be an integer, got {format_value(index)}")
        i = int(index)
        if not 0 <= i < length:
            raise ScriptError(line, f"index {i} out of range (0..{length - 1})")
        return i


def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)

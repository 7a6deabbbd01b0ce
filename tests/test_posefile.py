"""Tests of ur3dq.posefile: format v1, validation messages, append durability, round trip."""

from __future__ import annotations

import errno
import math
import os
import tempfile

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ur3dq import posefile
from ur3dq.dualquat import DualQuaternion
from ur3dq.errors import PoseFileError, UR3DQError, UsageError
from ur3dq.posefile import PoseFileWriteError, append, parse, read, write

# The example of design.md, verbatim.
EXAMPLE = """\
# ur3dq poses v1
# robot: UR3
# units: m rad
# frame: base -> flange
# tcp: 0 0 0 0 0 0
# name  rw rx ry rz  dw dx dy dz  [j1 j2 j3 j4 j5 j6 as recorded, rad]
home  0.0 0.0 0.7071067811865475 -0.7071067811865476  0.3140968322030644 -0.17674133995757757 0.0 0.0  0.0 -1.5707963267948966 0.0 -1.5707963267948966 0.0 0.0
"""

HEAD = "# ur3dq poses v1\n# robot: UR3\n"
IDENT = "1 0 0 0  0 0 0 0"          # identity pose
X10 = "1 0 0 0  0 0.05 0 0"        # 10 cm along x


def problems_of(text, path="f.ur3dq"):
    with pytest.raises(PoseFileError) as info:
        parse(text, path=path)
    assert info.value.exit_code == 2
    return info.value.problems


def one_problem(text):
    probs = problems_of(text)
    assert len(probs) == 1, probs
    return probs[0]


# ------------------------------------------------------------------ reading


def test_design_example_reads_exactly():
    pf = parse(EXAMPLE, path="ex.ur3dq")
    assert pf.robot.name == "UR3"
    assert pf.units == "m rad" and pf.frame == "base -> flange"
    assert pf.tcp.tolist() == [0.0] * 6
    assert pf.names() == ["home"]
    home = pf.poses[0]
    assert home.line == 7
    assert home.coefficients.tolist() == [
        0.0, 0.0, 0.7071067811865475, -0.7071067811865476,
        0.3140968322030644, -0.17674133995757757, 0.0, 0.0,
    ]
    assert home.joints.tolist() == [0.0, -1.5707963267948966, 0.0, -1.5707963267948966, 0.0, 0.0]
    # translation t = 2 d r*, worked by hand from the coefficients: (0, -0.19425, 0.69415)
    assert np.allclose(home.pose.translation, [0.0, -0.19425, 0.69415], atol=1e-9)


def test_comments_blank_lines_inline_comments_crlf_and_bom():
    text = "\ufeff# ur3dq poses v1\r\n# robot: ur3\r\n\r\n# a comment: not a header\r\na  " + X10 + "  # ten cm\r\n"
    pf = parse(text)
    assert pf.robot.name == "UR3"
    assert pf.names() == ["a"] and pf.poses[0].line == 5
    assert np.allclose(pf.poses[0].pose.translation, [0.1, 0, 0])


def test_either_sign_is_accepted_and_kept():
    pf = parse(HEAD + "a  -1 -0 -0 -0  -0 -0.05 -0 -0\n")
    assert pf.poses[0].coefficients.tolist()[:2] == [-1.0, -0.0]
    assert np.allclose(pf.poses[0].pose.translation, [0.1, 0, 0])


def test_tcp_header_and_tcp_frame():
    pf = parse("# ur3dq poses v1\n# robot: UR5e\n# tcp: 0 0 0.1 0 0 0\n# frame: base->tcp\n")
    assert pf.robot.name == "UR5e" and pf.tcp.tolist() == [0, 0, 0.1, 0, 0, 0]
    assert pf.frame == "base -> tcp" and pf.poses == []


def test_index_and_getitem():
    pf = parse(HEAD + f"a {IDENT}\nb {X10}\n")
    assert pf.index("b") == 1 and pf["b"].line == 4 and len(pf) == 2
    assert pf.coefficients().shape == (2, 8)
    with pytest.raises(UsageError, match="no pose named 'c'.*a, b"):
        pf.index("c")


def test_missing_magic_says_what_was_expected_and_found():
    p = one_problem("# robot: UR3\na " + IDENT + "\n")
    assert p.startswith("f.ur3dq:1: ")
    assert "'# ur3dq poses v1'" in p and "'# robot: UR3'" in p


def test_unknown_version():
    p = one_problem("# ur3dq poses v3\n# robot: UR3\nwhatever 1 2\n")
    assert p == "f.ur3dq:1: unknown pose file version 'v3'; this build of ur3dq reads v1 and v2 only"


def test_unknown_robot_lists_known_models():
    p = one_problem("# ur3dq poses v1\n# robot: UR7\n")
    assert p.startswith("f.ur3dq:2: unknown robot 'UR7'")
    for known in ("UR3", "UR5", "UR10", "UR3e", "UR5e", "UR10e", "UR16e"):
        assert known in p


def test_missing_robot_header():
    assert one_problem("# ur3dq poses v1\na " + IDENT + "\n") == (
        "f.ur3dq:2: missing header '# robot: MODEL' before the first pose"
    )


@pytest.mark.parametrize(
    "line, expect",
    [
        ("# units: mm deg", "f.ur3dq:3: unsupported units 'mm deg'"),
        ("# frame: world -> tool", "f.ur3dq:3: unsupported frame 'world -> tool'"),
        ("# tcp: 0 0 0.1", "f.ur3dq:3: bad tcp: expected 6 numbers"),
        ("# tcp: 0 0 x 0 0 0", "f.ur3dq:3: value 3 of the tcp is 'x', not a number"),
        ("# tcp: 0 0 inf 0 0 0", "f.ur3dq:3: value 3 of the tcp is inf"),
    ],
)
def test_bad_headers(line, expect):
    assert one_problem(HEAD + line + "\n").startswith(expect)


def test_flange_frame_with_nonzero_tcp_is_a_contradiction():
    p = one_problem(HEAD + "# frame: base -> flange\n# tcp: 0 0 0.1 0 0 0\n")
    assert p.startswith("f.ur3dq:3: frame 'base -> flange' contradicts the non-zero tcp")


def test_header_twice_and_header_after_pose():
    probs = problems_of(HEAD + "# robot: UR5\na " + IDENT + "\n# tcp: 0 0 0 0 0 0\n")
    assert probs == [
        "f.ur3dq:3: header 'robot' given twice (first on line 2)",
        "f.ur3dq:5: header 'tcp' after the first pose; headers must come before the poses",
    ]


@pytest.mark.parametrize(
    "pose_line, expect",
    [
        ("a 1 0 0 0 0 0 0", "wrong field count: expected a name and 8 numbers (or 14 with joints), found 7 numbers"),
        ("a " + IDENT + " 0 0 0", "wrong field count: expected a name and 8 numbers (or 14 with joints), found 11 numbers"),
        ("a 1 0 0 zero 0 0 0 0", "value 4 of the pose is 'zero', not a number"),
        ("a 1 0 0 1_0 0 0 0 0", "value 4 of the pose is '1_0', not a number"),
        ("a 1 0 0 0x1 0 0 0 0", "value 4 of the pose is '0x1', not a number"),
        ("a 1 0 0 NaN 0 0 0 0", "value 4 of the pose is NaN; every number must be finite"),
        ("a 1 0 0 0 -inf 0 0 0", "value 5 of the pose is -inf; every number must be finite"),
        ("a 1 0 0 0 1e400 0 0 0", "value 5 of the pose is 1e400, too large to be a finite number"),
        ("a " + IDENT + " 0 0 0 0 0 nan", "value 6 of the joints is nan; every number must be finite"),
        ("a 1.00001 0 0 0 0 0 0 0", "|r| = 1.00001, not 1 within 1e-06: the rotation is not a unit quaternion"),
        ("a 1 0 0 0 0.001 0 0 0", "r·d = 0.001, not 0 within 1e-06: not a rigid motion"),
        ("9a " + IDENT, "bad name '9a'"),
        ("a/b " + IDENT, "bad name 'a/b'"),
        ("a " + IDENT + " 0 0 0 0 0 7", "joint 6 = 7.0 rad is outside the UR3 range [-6.28318530717958"),
        ("a " + IDENT + " -6.3 0 0 0 0 0", "joint 1 = -6.3 rad is outside the UR3 range"),
    ],
)
def test_bad_pose_lines(pose_line, expect):
    p = one_problem(HEAD + pose_line + "\n")
    assert p.startswith("f.ur3dq:3: " + expect), p


def test_unit_and_rigidity_tolerance_is_1e_minus_6():
    s = 1 + 9e-7
    parse(HEAD + f"a {s!r} 0 0 0 0 0 0 0\nb 1 0 0 0 9e-7 0 0 0\n")  # within: accepted
    probs = problems_of(HEAD + f"a {1 + 2e-6!r} 0 0 0 0 0 0 0\nb 1 0 0 0 2e-6 0 0 0\n")
    assert [p.split(": ")[1].split(" =")[0] for p in probs] == ["|r|", "r·d"]


def test_joint_limits_are_inclusive():
    pf = parse(HEAD + "a " + IDENT + f" {2 * math.pi!r} {-2 * math.pi!r} 0 0 0 0\n")
    assert pf.poses[0].joints[0] == 2 * math.pi


def test_duplicate_name_points_to_first_line():
    probs = problems_of(HEAD + f"a {IDENT}\nb {X10}\n\na {X10}\n")
    assert probs == ["f.ur3dq:6: duplicate name 'a' (first used on line 3)"]


def test_all_problems_are_collected_in_line_order():
    text = HEAD + f"ok {IDENT}\nbad1 1 0 0\nbad2 1 0 0 x 0 0 0 0\nok {X10}\n# units: mm\n"
    probs = problems_of(text)
    assert [p.split(":")[1] for p in probs] == ["4", "5", "6", "7"]
    assert "duplicate name 'ok'" in probs[2]


def test_truncated_last_line():
    p = one_problem(HEAD + f"a {IDENT}\nb 1 0 0 0 0.0")
    assert p == "f.ur3dq:4: truncated last line: no newline at the end and 5 numbers instead of 8 or 14"
    # a complete last line without its newline is fine
    assert parse(HEAD + f"a {IDENT}\nb {X10}").names() == ["a", "b"]


def test_binary_garbage_names_the_line():
    text = HEAD.encode() + b"a " + IDENT.encode() + b"\n\xff\xfe\x00garbage\nb 1 0 0 0 0 0 0 0\x00\n"
    with pytest.raises(PoseFileError) as info:
        parse(text, path="g.ur3dq")
    assert info.value.problems == [
        "g.ur3dq:4: not UTF-8 text (byte 0xff at column 1); is this a binary file?",
        "g.ur3dq:5: control character U+0000 at column 18; is this a binary file?",
    ]


def test_random_binary_file_is_a_clean_error(tmp_path):
    path = tmp_path / "random.bin"
    path.write_bytes(bytes(np.random.default_rng(1).integers(0, 256, 50_000, dtype=np.uint8)))
    with pytest.raises(PoseFileError) as info:
        read(path)
    probs = info.value.problems
    assert probs[0].startswith(f"{path}:1: ")
    assert len(probs) <= posefile.MAX_PROBLEMS + 1
    assert all(p.startswith(str(path) + ":") for p in probs)


def test_problem_list_is_capped_and_counts_the_rest():
    text = HEAD + "".join(f"x{i} 1 2\n" for i in range(250))
    probs = problems_of(text)
    assert len(probs) == posefile.MAX_PROBLEMS + 1
    assert probs[-1] == "f.ur3dq: ... and 150 more problems"


@pytest.mark.parametrize("text", ["", "\n\n  \n"])
def test_empty_file(text):
    assert one_problem(text) == "f.ur3dq:1: empty file (expected the first line '# ur3dq poses v1')"


def test_file_not_found_and_directory(tmp_path):
    with pytest.raises(PoseFileError, match=r"nope\.ur3dq: no such file"):
        read(tmp_path / "nope.ur3dq")
    with pytest.raises(PoseFileError, match="is a directory"):
        read(tmp_path)


def test_unreadable_file_is_a_clean_error(tmp_path, monkeypatch):
    path = tmp_path / "locked.ur3dq"
    path.write_text(EXAMPLE)
    real_open = open

    def deny(file, *a, **k):
        if os.fspath(file) == str(path):
            raise PermissionError(errno.EACCES, "Permission denied")
        return real_open(file, *a, **k)

    monkeypatch.setattr("builtins.open", deny)
    with pytest.raises(PoseFileError) as info:
        read(path)
    assert info.value.problems == [f"{path}: cannot read it (Permission denied)"]


# ------------------------------------------------------------------ writing


def dq(rot_axis_angle=(0, 0, 1, 0.0), t=(0, 0, 0)):
    from pyquaternion import Quaternion

    ax, ang = rot_axis_angle[:3], rot_axis_angle[3]
    return DualQuaternion.from_rotation_translation(Quaternion(axis=ax, angle=ang), t)


def test_append_creates_header_then_reads_back(tmp_path):
    path = tmp_path / "new.ur3dq"
    q = [0.1, -1.2, 1.0, -0.5, 0.3, 0.2]
    assert append(path, dq((1, 0, 0, 0.3), (0.1, 0.2, 0.3)), joints=q) == "p1"
    text = path.read_text()
    assert text.startswith(
        "# ur3dq poses v1\n# robot: UR3\n# units: m rad\n# frame: base -> flange\n"
        "# tcp: 0.0 0.0 0.0 0.0 0.0 0.0\n# name "
    )
    pf = read(path)
    assert pf.names() == ["p1"] and pf.poses[0].joints.tolist() == q
    assert np.allclose(pf.poses[0].pose.translation, [0.1, 0.2, 0.3], atol=1e-15)


def test_append_never_rewrites_and_numbers_continue(tmp_path):
    path = tmp_path / "f.ur3dq"
    path.write_text(HEAD + f"home {IDENT}\np7 {X10}\n# note\n")
    before = path.read_bytes()
    assert append(path, dq()) == "p8"
    assert append(path, dq(), name="place") == "place"
    assert append(path, dq()) == "p9"
    after = path.read_bytes()
    assert after.startswith(before)
    assert read(path).names() == ["home", "p7", "p8", "place", "p9"]


def test_default_name_skips_taken_names(tmp_path):
    path = tmp_path / "f.ur3dq"
    path.write_text(HEAD + f"p1 {IDENT}\np2x {IDENT}\n")
    assert append(path, dq()) == "p2"


def test_append_after_a_last_line_without_newline(tmp_path):
    path = tmp_path / "f.ur3dq"
    path.write_text(HEAD + f"a {X10}")
    append(path, dq(), name="b")
    assert read(path).names() == ["a", "b"]


def test_append_writes_rw_nonnegative_sign(tmp_path):
    path = tmp_path / "f.ur3dq"
    neg = -np.array([0.5, 0.5, 0.5, 0.5, 0.0, 0.0, 0.0, 0.0])
    append(path, neg, name="a")
    line = path.read_text().splitlines()[-1].split()
    assert line[1:9] == ["0.5", "0.5", "0.5", "0.5", "0.0", "0.0", "0.0", "0.0"]
    # rw == 0: the first non-zero of rx ry rz is made positive
    append(path, [0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0], name="b")
    assert path.read_text().splitlines()[-1].split()[1:4] == ["-0.0", "-0.0", "1.0"]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(name="a"), "already has a pose named 'a' \\(line 3\\)"),
        (dict(name="2bad"), "bad pose name '2bad'"),
        (dict(robot="UR5"), "holds UR3 poses; cannot append a UR5 pose"),
        (dict(tcp=[0, 0, 0.1, 0, 0, 0]), "was recorded with tcp 0.0 0.0 0.0 0.0 0.0 0.0, not 0.0 0.0 0.1"),
        (dict(joints=[0, 0, 0, 0, 0, 9]), "joint 6 = 9.0 rad is outside the UR3 range"),
        (dict(joints=[0, 0, 0]), "joints are 6 finite angles"),
        (dict(robot="UR9"), "UR9"),
    ],
)
def test_append_refusals_leave_the_file_alone(tmp_path, kwargs, match):
    path = tmp_path / "f.ur3dq"
    path.write_text(HEAD + f"a {IDENT}\n")
    before = path.read_bytes()
    with pytest.raises(UsageError, match=match):
        append(path, dq(), **kwargs)
    assert path.read_bytes() == before


@pytest.mark.parametrize(
    "bad, match",
    [
        ([2, 0, 0, 0, 0, 0, 0, 0], "not a unit dual quaternion"),
        ([1, 0, 0, 0, 0.1, 0, 0, 0], "not a rigid motion"),
        ([1, 0, 0, 0, 0, 0, 0, float("nan")], "NaN"),
        ([1, 0, 0], "8 coefficients"),
    ],
)
def test_append_refuses_invalid_poses(tmp_path, bad, match):
    path = tmp_path / "f.ur3dq"
    with pytest.raises(UsageError, match=match):
        append(path, bad)
    assert not path.exists()


def test_append_to_an_invalid_file_is_refused(tmp_path):
    path = tmp_path / "f.ur3dq"
    path.write_text("not a pose file\n")
    with pytest.raises(PoseFileError, match="not a ur3dq pose file"):
        append(path, dq())
    assert path.read_text() == "not a pose file\n"


def test_append_tcp_file(tmp_path):
    path = tmp_path / "tcp.ur3dq"
    tcp = [0.0, 0.0, 0.15, 0.0, 0.0, 0.1]
    append(path, dq(), tcp=tcp, robot="ur5e")
    append(path, dq(), tcp=tcp, robot="UR5e")
    pf = read(path)
    assert pf.robot.name == "UR5e" and pf.tcp.tolist() == tcp and pf.frame == "base -> tcp"


def test_append_fsyncs_every_line(tmp_path, monkeypatch):
    path = tmp_path / "f.ur3dq"
    synced = []
    real_fsync = os.fsync

    def spy(fd):
        real_fsync(fd)
        st = os.fstat(fd)
        synced.append((st.st_dev, st.st_ino, st.st_size))

    monkeypatch.setattr(os, "fsync", spy)
    for _ in range(3):
        append(path, dq())
    # (a new file is written and fsynced under a temporary name, then linked: same inode)
    final = os.stat(path)
    synced_sizes = [size for dev, ino, size in synced if (dev, ino) == (final.st_dev, final.st_ino)]
    # one fsync per appended line, each covering the whole file as it then was
    assert len(synced_sizes) == 3 and synced_sizes[-1] == len(path.read_bytes())
    assert synced_sizes[0] < synced_sizes[1] < synced_sizes[2]


def test_disk_full_loses_nothing(tmp_path, monkeypatch):
    path = tmp_path / "f.ur3dq"
    append(path, dq(), name="a")
    append(path, dq(), name="b")
    before = path.read_bytes()
    real_write = os.write

    def half_then_full(fd, data):
        real_write(fd, data[: len(data) // 2])  # a partial line reaches the disk...
        raise OSError(errno.ENOSPC, "No space left on device")  # ...then the disk is full

    monkeypatch.setattr(os, "write", half_then_full)
    with pytest.raises(PoseFileWriteError) as info:
        append(path, dq(), name="c")
    monkeypatch.undo()
    err = info.value
    assert isinstance(err, UR3DQError) and not isinstance(err, UsageError) and err.exit_code == 1
    assert str(err) == f"Cannot write {path}: the disk is full; the file is unchanged."
    assert path.read_bytes() == before
    assert read(path).names() == ["a", "b"]


def test_disk_full_on_a_new_file_leaves_no_file(tmp_path, monkeypatch):
    path = tmp_path / "new.ur3dq"

    def full(fd, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "write", full)
    with pytest.raises(PoseFileWriteError, match="disk is full; no file was left behind"):
        append(path, dq())
    assert not path.exists()


def test_read_only_file_is_exit_code_1(tmp_path, monkeypatch):
    path = tmp_path / "ro.ur3dq"
    append(path, dq(), name="a")
    before = path.read_bytes()
    real_open = os.open

    def read_only(file, flags, *a, **k):
        if os.fspath(file) == str(path) and flags & (os.O_WRONLY | os.O_RDWR):
            raise PermissionError(errno.EACCES, "Permission denied")
        return real_open(file, flags, *a, **k)

    monkeypatch.setattr(os, "open", read_only)
    with pytest.raises(PoseFileWriteError) as info:
        append(path, dq())
    monkeypatch.undo()
    assert info.value.exit_code == 1
    assert str(info.value) == f"Cannot write {path}: Permission denied; nothing was written."
    assert path.read_bytes() == before


def test_write_creates_new_files_only(tmp_path):
    src = parse(EXAMPLE + f"other {X10}\n", path="ex")
    out = tmp_path / "copy.ur3dq"
    write(out, src)
    back = read(out)
    assert back.names() == ["home", "other"]
    for a, b in zip(src.poses, back.poses):
        assert np.array_equal(posefile.canonical_sign(a.coefficients), b.coefficients)
    with pytest.raises(UsageError, match="already exists"):
        write(out, src)
    assert [p.name for p in tmp_path.iterdir()] == ["copy.ur3dq"]  # no temporary left


# ------------------------------------------------------------------ round trip (hypothesis)

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
unit_component = st.floats(-1, 1, allow_nan=False, allow_infinity=False)


@st.composite
def poses(draw):
    r = np.array([draw(unit_component) for _ in range(4)])
    if np.linalg.norm(r) < 1e-3:
        r = np.array([1.0, 0, 0, 0])
    r = r / np.linalg.norm(r)
    t = np.array([draw(st.floats(-2, 2, allow_nan=False)) for _ in range(3)])
    c = DualQuaternion.from_rotation_translation(r, t).coefficients
    return c if draw(st.booleans()) else -c


joint_vectors = st.lists(st.floats(-2 * math.pi, 2 * math.pi, allow_nan=False), min_size=6, max_size=6)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(poses(), st.one_of(st.none(), joint_vectors)), min_size=1, max_size=5))
def test_round_trip_is_bit_identical(items):
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "rt.ur3dq")
        for c, q in items:
            append(path, c, joints=q)
        pf = read(path)
    assert len(pf.poses) == len(items)
    for (c, q), p in zip(items, pf.poses):
        expected = posefile.canonical_sign(c)
        assert p.coefficients[0] >= 0
        assert p.coefficients.tobytes() == expected.tobytes()  # bit-identical, -0.0 included
        if q is None:
            assert p.joints is None
        else:
            assert np.asarray(q, dtype=float).tobytes() == p.joints.tobytes()


@settings(max_examples=200, deadline=None)
@given(poses())
def test_canonical_sign_is_the_same_pose_with_rw_nonnegative(c):
    k = posefile.canonical_sign(c)
    assert k[0] >= 0
    assert np.array_equal(k, c) or np.array_equal(k, -c)
    assert np.array_equal(posefile.canonical_sign(-c), k) or c[0] == 0

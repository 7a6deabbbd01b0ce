"""``ur3dq show`` and ``ur3dq.plot``: real PNGs of the requested size that show the arm where it is."""

from __future__ import annotations

import math
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from e2e_helpers import cli
from ur3dq import plot, posefile
from ur3dq.kinematics import forward_kinematics

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "poses" / "pick_and_place.ur3dq"
HOME = [0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0]


def png_size(path):
    """(width, height) from the PNG's IHDR chunk, read here without matplotlib."""
    data = Path(path).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG file"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def pixels(path):
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"), dtype=int)


def ink(img):
    """Mask of pixels that are not (near) white."""
    return np.any(img < 235, axis=2)


def assert_not_blank(path):
    img = pixels(path)
    mask = ink(img)
    assert 0.01 < mask.mean() < 0.8, f"{mask.mean():.3f} of the picture is drawn"
    colours = {tuple(c) for c in img.reshape(-1, 3)[:: 7]}
    assert len(colours) > 20


def drawn_near(img, point, radius=3):
    x, y = int(round(point[0])), int(round(point[1]))
    patch = img[max(0, y - radius): y + radius + 1, max(0, x - radius): x + radius + 1]
    return bool(ink(patch).any())


def write_file(path, qs):
    text = posefile.header_lines("UR3")
    for name, q in qs:
        text += posefile.format_pose_line(name, forward_kinematics(q), joints=q) + "\n"
    Path(path).write_text(text)
    return path


def test_show_file_writes_png_of_requested_size(tmp_path):
    out = tmp_path / "path.png"
    res = cli("show", EXAMPLE, "-o", out, "--size", "640x480", "--json")
    assert res.code == 0, res.err
    assert png_size(out) == (640, 480)
    assert_not_blank(out)
    data = res.json()
    assert data["kind"] == "poses" and (data["width"], data["height"]) == (640, 480)
    assert [p["name"] for p in data["poses"]] == posefile.read(EXAMPLE).names()
    # every tool point lies inside the picture and has ink on it
    img = pixels(out)
    for p in data["poses"]:
        x, y = p["screen_px"]["tool"]
        assert 0 <= x < 640 and 0 <= y < 480
        assert drawn_near(img, (x, y))


@pytest.mark.parametrize("args, size", [
    (("--width", "500"), (500, round(500 * plot.DEFAULT_SIZE[1] / plot.DEFAULT_SIZE[0]))),
    (("--width", "333", "--height", "257"), (333, 257)),
    ((), plot.DEFAULT_SIZE),
])
def test_width_and_height_options(tmp_path, args, size):
    out = tmp_path / "x.png"
    res = cli("show", EXAMPLE, "-o", out, *args)
    assert res.code == 0, res.err
    assert png_size(out) == size


def test_show_solutions(tmp_path):
    out = tmp_path / "pick.png"
    res = cli("show", EXAMPLE, "--solutions", "pick", "-o", out, "--size", "1200x600", "--json")
    assert res.code == 0, res.err
    assert png_size(out) == (1200, 600)
    assert_not_blank(out)
    data = res.json()
    sols = data["solutions"]
    assert data["kind"] == "solutions" and data["pose"] == "pick"
    assert len(sols) == 8                                     # a generic pose: eight configurations
    pose = posefile.read(EXAMPLE)["pick"].pose
    for s in sols:                                            # each panel is a real solution of the pose
        assert forward_kinematics(s["joints_rad"]).isclose(pose, atol=1e-9)
        assert set(s["configuration"]) == {"shoulder", "elbow", "wrist"}
    confs = {tuple(sorted(s["configuration"].items())) for s in sols}
    assert len(confs) == 8                                    # all eight branches, each once
    chosen = [s for s in sols if s["chosen"]]
    assert len(chosen) == 1
    checked = {p["name"]: p for p in cli("check", EXAMPLE, "--json").json()["poses"]}
    assert chosen[0]["joints_rad"] == pytest.approx(checked["pick"]["joints_rad"], abs=1e-9)
    assert chosen[0]["label"].startswith("★")
    # panels side by side: the tool points of the first row sit left to right
    xs = [s["screen_px"]["tool"][0] for s in sols[:4]]
    assert xs == sorted(xs)


def test_home_pose_is_drawn_upright(tmp_path):
    out = tmp_path / "home.png"
    pic = plot.draw_poses([HOME], ["home"], out, size=(400, 500))
    assert png_size(out) == (400, 500)
    arm = pic.arms[0]
    s = arm.screen
    # z up in the picture: the flange (0.69 m high) is well above the base, and so is the elbow
    assert s[arm.FLANGE, 1] < s[arm.BASE, 1] - 100
    assert s[arm.ELBOW, 1] < s[arm.SHOULDER, 1] < s[arm.BASE, 1]
    # the upper arm and forearm are vertical: nearly the same screen x as the base
    assert abs(s[arm.WRIST1, 0] - s[arm.SHOULDER, 0]) < 0.1 * abs(s[arm.FLANGE, 1] - s[arm.BASE, 1])
    img = pixels(out)
    for k in (arm.BASE, arm.SHOULDER, arm.ELBOW, arm.WRIST1, arm.FLANGE):
        assert drawn_near(img, s[k]), f"nothing drawn at joint {k}"
    # a point halfway up the vertical upper arm has ink; the picture's empty corner has none
    mid = (s[arm.SHOULDER] + s[arm.ELBOW]) / 2
    assert drawn_near(img, mid)
    assert not drawn_near(img, (3, 3))


def test_arm_pointing_down_is_drawn_below_the_base(tmp_path):
    down = [0.0, math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0]   # upper arm straight down through the floor
    pic = plot.draw_poses([down], ["down"], tmp_path / "down.png", size=(400, 500))
    arm = pic.arms[0]
    assert arm.points[arm.ELBOW, 2] < 0
    assert arm.screen[arm.ELBOW, 1] > arm.screen[arm.SHOULDER, 1] + 50


def test_unreachable_pose_left_out_exit_3(tmp_path):
    src = write_file(tmp_path / "u.ur3dq", [("a", [0.5, -1.2, 1.1, -0.7, 0.9, 0.3])])
    with open(src, "a") as f:
        f.write("far  1 0 0 0  0 0.5 0 0\n")
    out = tmp_path / "u.png"
    res = cli("show", src, "-o", out, "--json")
    assert res.code == 3
    assert png_size(out) == plot.DEFAULT_SIZE
    data = res.json()
    assert data["skipped"] == ["far"] and [p["name"] for p in data["poses"]] == ["a"]
    assert "far" in res.err
    sol = cli("show", src, "--solutions", "far", "-o", tmp_path / "far.png")
    assert sol.code == 3 and not (tmp_path / "far.png").exists()


def test_bad_size_and_bad_output_are_usage_errors(tmp_path):
    res = cli("show", EXAMPLE, "-o", tmp_path / "a.png", "--size", "wide")
    assert res.code == 2 and "WIDTHxHEIGHT" in res.err
    res = cli("show", EXAMPLE, "-o", tmp_path / "a.png", "--width", "10")
    assert res.code == 2 and "pixels" in res.err
    res = cli("show", EXAMPLE, "-o", tmp_path / "no" / "such" / "dir" / "a.png")
    assert res.code == 2 and "does not exist" in res.err
    res = cli("show", EXAMPLE, "--solutions", "nope", "-o", tmp_path / "b.png")
    assert res.code == 2 and "nope" in res.err
    assert not list(tmp_path.glob("*.png"))


def test_missing_matplotlib_says_how_to_install(tmp_path):
    code = ("import sys\nsys.modules['matplotlib'] = None\nfrom ur3dq.cli import main\n"
            "main(sys.argv[1:])\n")
    proc = subprocess.run([sys.executable, "-c", code, "show", str(EXAMPLE), "-o", str(tmp_path / "x.png")],
                          capture_output=True, text=True, timeout=60, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 2
    assert "pip install 'ur3dq[plot]'" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "x.png").exists()


def test_fk_plot_draws_one_configuration(tmp_path):
    out = tmp_path / "fk.png"
    res = cli("fk", "0", "-90", "0", "-90", "0", "0", "--deg", "--plot", out, "--json")
    assert res.code == 0, res.err
    assert res.json()["position_m"][2] == pytest.approx(0.69415, abs=1e-9)   # the fk result is still printed
    assert png_size(out) == plot.DEFAULT_SIZE
    assert_not_blank(out)
    # the same picture as plot.draw_configuration draws: the upright home pose
    pic = plot.draw_configuration(HOME, tmp_path / "again.png")
    assert pic.arms[0].screen[pic.arms[0].FLANGE, 1] < pic.arms[0].screen[pic.arms[0].BASE, 1]
    assert (pixels(out) == pixels(tmp_path / "again.png")).all()


def test_tool_point_follows_the_files_tcp(tmp_path):
    tcp = [0.0, 0.0, 0.2, 0.0, 0.0, 0.0]
    text = posefile.header_lines("UR3", tcp=tcp)
    q = [0.5, -1.2, 1.1, -0.7, 0.9, 0.3]
    text += posefile.format_pose_line("a", forward_kinematics(q, tcp=tcp), joints=q) + "\n"
    src = tmp_path / "tcp.ur3dq"
    src.write_text(text)
    data = cli("show", src, "-o", tmp_path / "t.png", "--size", "300x300", "--json").json()
    pose = data["poses"][0]
    assert pose["tool_point_m"] == pytest.approx(forward_kinematics(q, tcp=tcp).translation.tolist(), abs=1e-12)
    assert pose["screen_px"]["tool"] != pose["screen_px"]["flange"]


# --- issue 11 item 7: legend, floor, ticks and units, elbow mark, small sizes, formats, fk title -------------

ELBOW_DOWN = [0.0, 1.2, -1.0, 0.0, 0.0, 0.0]       # shoulder turned below the horizontal: elbow at z < 0
MAGIC = {".png": b"\x89PNG\r\n\x1a\n", ".pdf": b"%PDF-"}


def file_kind(path):
    data = Path(path).read_bytes()
    for ext, magic in MAGIC.items():
        if data.startswith(magic):
            return ext
    if data.lstrip().startswith(b"<?xml") and b"<svg" in data[:1000]:
        return ".svg"
    return None


@pytest.mark.parametrize("ext", [".png", ".svg", ".pdf"])
def test_output_format_follows_the_extension(tmp_path, ext):
    out = tmp_path / f"path{ext.upper() if ext == '.pdf' else ext}"
    res = cli("show", EXAMPLE, "-o", out)
    assert res.code == 0, res.err
    assert file_kind(out) == ext
    fk_out = tmp_path / f"fk{ext}"
    assert cli("fk", "0", "-90", "0", "-90", "0", "0", "--deg", "--plot", fk_out).code == 0
    assert file_kind(fk_out) == ext


@pytest.mark.parametrize("args", [("show", str(EXAMPLE), "-o"), ("fk", "0", "0", "0", "0", "0", "0", "--plot")])
@pytest.mark.parametrize("name", ["s.jpg", "s", "s.png.bak"])
def test_other_extensions_are_refused_in_one_sentence(tmp_path, args, name):
    out = tmp_path / name
    res = cli(*args, out)
    assert res.code == 2, res.err
    assert "Traceback" not in res.err
    assert "is not one of .png, .svg, .pdf" in res.err and res.err.strip().count("\n") == 0
    assert not out.exists() and not list(tmp_path.iterdir())


def test_legend_names_every_pose_in_its_arm_colour(tmp_path):
    pf = posefile.read(EXAMPLE)
    names, qs = [p.name for p in pf.poses], [p.joints for p in pf.poses]
    pic = plot.draw_poses(qs, names, tmp_path / "a.png", size=(400, 300))
    (ax,) = pic.axes
    legend = ax.get_legend()
    labels = [t.get_text() for t in legend.get_texts()]
    assert labels[:len(names)] == names
    assert labels[len(names):] == ["joint move"]           # a v1 path: joint moves; no elbow below the base
    arm_lines = [ln for ln in ax.get_lines() if ln.get_linestyle() == "-" and ln.get_linewidth() == 2.5]
    assert len(arm_lines) == len(names)
    for handle, line in zip(legend.legend_handles, arm_lines):
        assert handle.get_color() == line.get_color()


def test_floor_plane_at_z0_in_every_panel(tmp_path):
    pic = plot.draw_solutions([HOME, ELBOW_DOWN], ["a", "b"], tmp_path / "s.png", size=(400, 300))
    for ax in pic.axes + plot.draw_poses([HOME], ["h"], tmp_path / "p.png").axes:
        floors = [c for c in ax.collections if c.get_gid() == plot.FLOOR_GID]
        assert len(floors) == 1
        verts = np.asarray(floors[0]._faces, dtype=float).reshape(-1, 3)     # the 3D corners
        assert len(verts) == 4 and np.allclose(verts[:, 2], 0.0)
        xs = verts[:, 0]
        assert xs.min() == pytest.approx(ax.get_xlim()[0]) and xs.max() == pytest.approx(ax.get_xlim()[1])


@pytest.mark.parametrize("size", [(400, 300), (1600, 1200)])
def test_every_panel_has_tick_labels_and_axis_labels_in_metres(tmp_path, size):
    pf = posefile.read(EXAMPLE)
    pics = [plot.draw_poses([p.joints for p in pf.poses], [p.name for p in pf.poses], tmp_path / "p.png", size=size),
            plot.draw_solutions([HOME, ELBOW_DOWN, HOME, HOME, HOME, HOME, HOME, HOME], list("abcdefgh"),
                                tmp_path / "s.png", size=size, title="eight"),
            plot.draw_configuration(HOME, tmp_path / "c.png", size=size)]
    for pic in pics:
        assert pic.axes
        for ax in pic.axes:
            for axis, name in ((ax.xaxis, "x"), (ax.yaxis, "y"), (ax.zaxis, "z")):
                assert axis.get_label_text() == f"{name} [m]"
                shown = [t.get_text() for t in axis.get_ticklabels() if t.get_visible() and t.get_text()]
                assert len(shown) >= 2, (name, shown)


@pytest.mark.parametrize("size", [(400, 300), (1600, 1200)])
def test_titles_and_axis_labels_are_inside_the_picture(tmp_path, size):
    pf = posefile.read(EXAMPLE)
    pics = [plot.draw_poses([p.joints for p in pf.poses], [p.name for p in pf.poses], tmp_path / "p.png", size=size,
                            title=f"{EXAMPLE.name} (UR3, 8 poses)"),
            plot.draw_solutions([HOME, ELBOW_DOWN] * 4, [f"left, up, flipped\n-31 -65 129 -154 -90 -31 deg"] * 8,
                                tmp_path / "s.png", size=size, title="pick: 8 inverse-kinematics solutions (UR3)"),
            plot.draw_configuration(HOME, tmp_path / "c.png", size=size)]
    for pic in pics:
        fig = pic.figure
        renderer = fig.canvas.get_renderer()
        texts = [ax.title for ax in pic.axes] + ([fig._suptitle] if fig._suptitle else [])
        texts += [axis.label for ax in pic.axes for axis in (ax.xaxis, ax.yaxis, ax.zaxis)]
        assert len(texts) >= 4 * len(pic.axes)
        for text in texts:
            if not text.get_text():
                continue
            bb = text.get_window_extent(renderer)
            assert bb.x0 >= -1 and bb.y0 >= -1 and bb.x1 <= size[0] + 1 and bb.y1 <= size[1] + 1, \
                (text.get_text(), bb)
        titles = [ax.title.get_window_extent(renderer) for ax in pic.axes if ax.title.get_text()]
        for i, a in enumerate(titles):        # panel titles do not run into each other
            for b in titles[i + 1:]:
                assert not a.overlaps(b)
        assert png_size(pic.path) == size


def elbow_marks(ax):
    return [ln for ln in ax.get_lines() if ln.get_gid() == plot.ELBOW_MARK_GID]


def test_elbow_below_base_is_marked_exactly_when_it_is(tmp_path):
    assert plot._arm_points(ELBOW_DOWN, plot_robot(), None)[plot.ArmDrawing.ELBOW, 2] < 0
    assert plot._arm_points(HOME, plot_robot(), None)[plot.ArmDrawing.ELBOW, 2] > 0
    pic = plot.draw_solutions([HOME, ELBOW_DOWN], ["home", "down"], tmp_path / "s.png", size=(400, 300))
    assert [a.elbow_below_base for a in pic.arms] == [False, True]
    assert [len(elbow_marks(ax)) for ax in pic.axes] == [0, 1]
    mark = elbow_marks(pic.axes[1])[0]
    x, y, z = (np.asarray(v, dtype=float)[0] for v in mark.get_data_3d())
    assert [x, y, z] == pytest.approx(pic.arms[1].points[plot.ArmDrawing.ELBOW].tolist())
    assert "elbow below base" in pic.axes[1].title.get_text()
    assert "elbow below base" not in pic.axes[0].title.get_text()

    both = plot.draw_poses([HOME, ELBOW_DOWN], ["home", "down"], tmp_path / "p.png")
    (ax,) = both.axes
    assert len(elbow_marks(ax)) == 1
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["home", "down", "joint move", "elbow below base"]
    upright = plot.draw_poses([HOME], ["home"], tmp_path / "h.png")
    assert elbow_marks(upright.axes[0]) == []
    assert [t.get_text() for t in upright.axes[0].get_legend().get_texts()] == ["home"]


def test_show_solutions_marks_the_elbow_down_solutions(tmp_path):
    from ur3dq.kinematics import joint_positions

    data = cli("show", EXAMPLE, "--solutions", "pick", "-o", tmp_path / "s.png", "--json").json()
    expected = [bool(joint_positions(s["joints_rad"], "UR3")[2][2] < 0) for s in data["solutions"]]
    assert any(expected) and not all(expected)             # this pose has both kinds
    pic = plot.draw_solutions([s["joints_rad"] for s in data["solutions"]], [s["label"] for s in data["solutions"]],
                              tmp_path / "again.png", size=(400, 300))     # the marks, not the pixels: a small one
    assert [len(elbow_marks(ax)) for ax in pic.axes] == [int(e) for e in expected]


def plot_robot():
    from ur3dq.robots import get_robot

    return get_robot("UR3")


def test_fk_plot_title_names_the_model_and_the_tcp_position(tmp_path):
    q = [0.3, -1.2, 1.0, -1.4, 1.2, 0.3]
    tcp = [0.0, 0.0, 0.1, 0.0, 0.0, 0.0]
    pic = plot.draw_configuration(q, tmp_path / "c.png", robot="UR5e", tcp=tcp, size=(400, 300))
    title = pic.axes[0].title.get_text()
    x, y, z = (1000 * v for v in forward_kinematics(q, robot="UR5e", tcp=tcp).translation)
    assert title.startswith("UR5e: TCP at ")
    assert f"x {x:.1f}, y {y:.1f}, z {z:.1f} mm" in title
    res = cli("--robot", "UR5e", "fk", "0.3", "-1.2", "1.0", "-1.4", "1.2", "0.3", "--tcp", "0 0 0.1 0 0 0",
              "--plot", tmp_path / "cli.png")
    assert res.code == 0, res.err
    plot.draw_configuration(q, tmp_path / "d.png", robot="UR5e", tcp=tcp)     # the CLI's picture, same size
    assert (pixels(tmp_path / "cli.png") == pixels(tmp_path / "d.png")).all()

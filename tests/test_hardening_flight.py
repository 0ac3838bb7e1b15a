"""Issue 14, flight folders: bounded images, frame-level failures, flight.toml keys, summarised
problems and the detect options' limits. Each bad input is built in tmp_path from the tiny
flight; each test names the case of the issue it guards."""

from __future__ import annotations

import os
import shutil
import struct
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from throwcli import config
from throwcli.cli.app import app
from throwcli.config import DetectParams
from throwcli.detect.params import check_params
from throwcli.errors import InputError, ParameterError
from throwcli.io import images
from throwcli.io.flight import FrameProblem, load_flight, summarise_problems
from throwcli.io.images import ImageSizeError, load_grey_bmp, save_grey_bmp
from throwcli.io.table import read_rows

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def errors(result) -> list[str]:
    return [ln for ln in result.stderr.splitlines() if ln.startswith("error:")]


def rle_bmp(path, width: int, height: int) -> None:
    """A ~1 KB RLE8 BMP that declares width x height px (one end-of-bitmap code)."""
    dib = struct.pack("<IiiHHIIiiII", 40, width, height, 1, 8, 1, 0, 0, 0, 256, 0)
    data = b"\x00\x01"
    off = 14 + 40 + 1024
    path.write_bytes(b"BM" + struct.pack("<IHHI", off + len(data), 0, 0, off) + dib + bytes(1024) + data)


def raw_bmp(path, width: int, height: int, bpp: int, compression: int) -> None:
    """An uncompressed-sized BMP with any header fields (for headers OpenCV refuses)."""
    dib = struct.pack("<IiiHHIIiiII", 40, width, height, 1, bpp, compression, 0, 0, 0, 0, 0)
    pal = bytes(1024) if bpp <= 8 else b""
    data = bytes(((width * bpp + 31) // 32) * 4 * height)
    off = 54 + len(pal)
    path.write_bytes(b"BM" + struct.pack("<IHHI", off + len(data), 0, 0, off) + dib + pal + data)


def detect(flight, tmp_path, *args):
    out = tmp_path / "out"
    r = run("detect", flight, "--out", out, *args)
    tracks = pd.read_csv(out / "tracks.csv") if (out / "tracks.csv").exists() else None
    return r, tracks


def assert_frame_status(r, tracks, frame: int, status: str, fragment: str):
    assert r.exit_code == 3, r.output
    assert tracks is not None, "the good frames' tracks.csv must be written"
    assert list(tracks.frame) == [0, 1, 2, 3]
    st = tracks.set_index("frame").status
    assert st[frame] == status, tracks
    assert (st.drop(frame) == "ok").all(), tracks
    lines = errors(r)
    assert len(lines) == 1 and fragment in lines[0], lines


# --- 1. resource bounds before allocating --------------------------------------------------


@pytest.mark.parametrize("side", [32000, 40000])
def test_huge_rle_subimage_is_a_frame_status(tiny_flight, tmp_path, side):
    rle_bmp(tiny_flight / "left" / "000001.bmp", side, side)
    r, tracks = detect(tiny_flight, tmp_path)
    assert_frame_status(r, tracks, 1, "too_large", f"000001.bmp: BMP declares {side}x{side} px, larger than the 2048x800 camera frame")


@pytest.mark.parametrize("shape, fragment", [
    ((40000, 40000), "maximum 16384 px per side"),
    ((16000, 16000), "more than the maximum"),
])
def test_image_size_is_checked_from_the_header_before_decoding(tmp_path, monkeypatch, shape, fragment):
    p = tmp_path / "big.bmp"
    rle_bmp(p, *shape)

    def boom(*a, **k):
        raise AssertionError("decoded an image the header already rules out")

    monkeypatch.setattr(images, "decode_grey", boom)
    with pytest.raises(ImageSizeError, match=fragment):
        load_grey_bmp(p)
    with pytest.raises(ImageSizeError, match="camera frame"):
        load_grey_bmp(p, max_shape=(800, 2048))


def test_file_longer_than_any_allowed_bmp_is_not_read(tmp_path, monkeypatch):
    p = tmp_path / "long.bmp"
    save_grey_bmp(p, np.zeros((10, 10), np.uint8))
    with p.open("r+b") as fh:  # sparse: no disk used
        fh.truncate(300 * 1024 * 1024)
    monkeypatch.setattr(type(p), "read_bytes", lambda self: (_ for _ in ()).throw(AssertionError("read")))
    with pytest.raises(ImageSizeError, match="bytes, more than a BMP"):
        load_grey_bmp(p, max_shape=(800, 2048))


def test_background_too_large_is_flight_level_naming_it(tiny_flight, tmp_path):
    rle_bmp(tiny_flight / "background_left.bmp", 40000, 40000)
    r, tracks = detect(tiny_flight, tmp_path)
    assert r.exit_code == 3, r.output
    lines = errors(r)
    assert len(lines) == 1 and "background_left.bmp: image is 40000x40000, expected 2048x800" in lines[0]


def test_opencv_bounds_are_set_before_cv2_is_imported(tmp_path):
    # a 17000x1 PNG is a few bytes: OpenCV itself must refuse it once throwcli is imported
    import cv2

    ok, buf = cv2.imencode(".png", np.zeros((1, config.MAX_IMAGE_SIDE_PX + 1), np.uint8))
    assert ok
    png = tmp_path / "wide.png"
    png.write_bytes(buf.tobytes())
    code = (
        "import os, throwcli, cv2\n"
        "print(os.environ['OPENCV_IO_MAX_IMAGE_WIDTH'], os.environ['OPENCV_IO_MAX_IMAGE_PIXELS'])\n"
        "try:\n    img = cv2.imread(r'%s', cv2.IMREAD_UNCHANGED)\nexcept cv2.error:\n    img = None\n"
        "print(img is None)\n" % png
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("OPENCV_")}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == [str(config.MAX_IMAGE_SIDE_PX), str(config.MAX_IMAGE_PIXELS), "True"]
    assert "[ERROR" not in p.stderr  # OpenCV's own log stays quiet


# --- 2. flight.toml keys ------------------------------------------------------------------


def _toml(d, key: str, value: str) -> None:
    p = d / "flight.toml"
    lines = [ln for ln in p.read_text().splitlines() if not ln.startswith(f"{key} =")]
    p.write_text(f"{key} = {value}\n" + "\n".join(lines) + "\n")


@pytest.mark.parametrize("key, value, fragment", [
    ("fps", "1e-300", "'fps' must be above 0 and at most 1000000, got 1e-300"),
    ("fps", "true", "'fps' must be a number, got True"),
    ("fps", "nan", "'fps' must be finite"),
    ("catch_zone", "5", "[catch_zone] must be a table, got 5"),
    ("catch_zone", '"abc"', "[catch_zone] must be a table, got 'abc'"),
    ("detection", "[1]", "[detection] must be a table"),
    ("frames", "1e12", "'frames' must be at least 0 and at most 1000000000, got 1000000000000.0"),
    ("frames", "1000000", "'frames' = 1000000 names 999996 frames that have no image and no offsets row"),
    ("frames", "true", "'frames' must be a number, got True"),
    ("frames", "3.5", "'frames' must be an integer"),
    ("ball_radius_m", "1e300", "'ball_radius_m' must be at least 0.001 and at most 1000"),
    ("ball_radius_m", "1e-300", "'ball_radius_m' must be at least 0.001 and at most 1000"),
    ("ball_radius_m", "0", "'ball_radius_m' must be at least 0.001 and at most 1000"),
    ("ball_radius_m", "false", "'ball_radius_m' must be a number"),
    ("world_from_left", "[[true,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]", "'world_from_left' must be a number, got True"),
    ("world_from_left", "[[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]", "'world_from_left' rotation part is not a rotation"),
    ("world_from_left", "[[1,0,0],[0,1,0]]", "'world_from_left' must be a 4x4 list of numbers"),
])
def test_bad_flight_toml_value_exit_3_naming_key(tiny_flight, tmp_path, key, value, fragment):
    _toml(tiny_flight, key, value)
    r, _ = detect(tiny_flight, tmp_path)
    assert r.exit_code == 3, r.output
    lines = errors(r)
    assert len(lines) == 1, r.stderr
    assert "flight.toml" in lines[0] and fragment in lines[0], lines[0]


@pytest.mark.parametrize("table, fragment", [
    ("[detection]\nlow = -1\n", "'detection.low' must be at least 0"),
    ("[detection]\nlow = true\n", "'detection.low' must be a number"),
    ("[detection]\nradius_range = [0, 10]\n", "'detection.radius_range' must be positive"),
    ("[detection]\nlight_profile = [[0, 3.5, 10, 20]]\n", "'detection.light_profile' must be an integer"),
    ("[catch_zone]\nradius = true\n", "'catch_zone.radius' must be a number"),
    ("[catch_zone]\ncentre = [0, 0, inf]\n", "'catch_zone.centre' must be finite"),
])
def test_bad_flight_toml_table_value(tiny_flight, tmp_path, table, fragment):
    p = tiny_flight / "flight.toml"
    p.write_text(p.read_text() + table)
    r, _ = detect(tiny_flight, tmp_path)
    assert r.exit_code == 3, r.output
    lines = errors(r)
    assert len(lines) == 1 and "flight.toml" in lines[0] and fragment in lines[0], lines


def test_frames_million_fails_fast_before_enumerating(tiny_flight, monkeypatch):
    _toml(tiny_flight, "frames", "999999999")
    import throwcli.io.flight as fl_mod

    made = []
    real = fl_mod.FrameEntry

    def counting(*a, **k):
        made.append(1)
        return real(*a, **k)

    monkeypatch.setattr(fl_mod, "FrameEntry", counting)
    with pytest.raises(InputError, match="'frames' = 999999999 names"):
        load_flight(tiny_flight)
    assert len(made) < 100


def test_unknown_key_is_a_warning(tiny_flight, tmp_path):
    _toml(tiny_flight, "fsp", "110")
    r, tracks = detect(tiny_flight, tmp_path)
    assert r.exit_code == 0, r.output
    assert "unknown key 'fsp' ignored" in r.stderr


# --- 3. one bad frame does not lose the flight -----------------------------------------------


@pytest.mark.parametrize("shape", [(1, 1), (2, 2), (1, 300)])
def test_tiny_subimage_is_too_small(tiny_flight, tmp_path, shape):
    for cam in ("left", "right"):
        save_grey_bmp(tiny_flight / cam / "000002.bmp", np.zeros(shape, np.uint8))
    r, tracks = detect(tiny_flight, tmp_path)
    h, w = shape
    assert_frame_status(r, tracks, 2, "too_small", f"left/000002.bmp: {w}x{h} subimage is smaller than 3x3 px")


def test_unicode_digit_file_name_is_ignored_with_one_warning(tiny_flight, tmp_path):
    shutil.copyfile(tiny_flight / "left" / "000002.bmp", tiny_flight / "left" / "².bmp")
    shutil.copyfile(tiny_flight / "left" / "000002.bmp", tiny_flight / "left" / "notes.txt")
    r, tracks = detect(tiny_flight, tmp_path)
    assert r.exit_code == 0, r.output
    warn = [ln for ln in r.stderr.splitlines() if ln.startswith("warning:") and "ignored" in ln]
    assert len(warn) == 1 and "2 entries ignored" in warn[0] and "'².bmp'" in warn[0], r.stderr
    assert (tracks.status == "ok").all()


def test_unicode_digit_offsets_frame_names_the_line(tiny_flight, tmp_path):
    p = tiny_flight / "offsets.csv"
    p.write_text(p.read_text() + "²,left,1,2\n")
    r, _ = detect(tiny_flight, tmp_path)
    assert r.exit_code == 3
    assert "offsets.csv: line 10: frame '²' is not a frame number" in errors(r)[0]


@pytest.mark.parametrize("frame", [0, 2])
def test_narrow_left_image_is_blamed_on_the_left_file(tiny_flight, tmp_path, frame):
    p = tiny_flight / "left" / f"{frame:06d}.bmp"
    save_grey_bmp(p, load_grey_bmp(p)[:, :299])
    r, tracks = detect(tiny_flight, tmp_path)
    assert_frame_status(r, tracks, frame, "size_mismatch", f"left/{frame:06d}.bmp: frame {frame}: left subimage is 299x300, the flight's subimages are 300x300")
    assert "right/" not in errors(r)[0].split(":")[1]


# --- 4. messages ----------------------------------------------------------------------------


def test_empty_left_folder_is_one_line(tiny_flight, tmp_path):
    for p in (tiny_flight / "left").iterdir():
        p.unlink()
    r, tracks = detect(tiny_flight, tmp_path)
    assert r.exit_code == 3
    assert errors(r) == [f"error: {tiny_flight / 'left'}: frames 0-3: no left image (right image has no partner)"]
    assert (tracks.status == "no_left").all()


def test_frames_beyond_the_files_is_one_line(tiny_flight, tmp_path):
    _toml(tiny_flight, "frames", "40")
    r, tracks = detect(tiny_flight, tmp_path)
    assert r.exit_code == 3
    assert errors(r) == [f"error: {tiny_flight / 'left'}: frames 4-39: no left image"]
    assert len(tracks) == 40 and (tracks.status[:4] == "ok").all()


def test_summary_groups_ranges_and_caps_lines(tmp_path):
    d = tmp_path / "left"
    same = [FrameProblem("no_left", d, "no left image", f, where=f"frame {f}") for f in (3, 4, 5, 9, 11, 12)]
    lines = summarise_problems(same)
    assert lines == [f"{d}: frames 3-5, 9, 11-12: no left image"]
    one = summarise_problems(same[:1])
    assert one == [f"{d}: frame 3: no left image"]
    many = [FrameProblem("unreadable", d / f"{f:06d}.bmp", f"truncated BMP: {f} bytes", f, group=d) for f in range(50)]
    lines = summarise_problems(many, max_lines=10)
    assert len(lines) == 10 and lines[-1].startswith("... and 41 more")


def test_bom_in_offsets_is_accepted(tiny_flight, tmp_path):
    p = tiny_flight / "offsets.csv"
    p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())
    r, tracks = detect(tiny_flight, tmp_path)
    assert r.exit_code == 0, r.output
    assert (tracks.status == "ok").all()
    assert [c["frame"] for _, c in read_rows(p, ["frame", "camera"])][:2] == ["0", "0"]


def test_non_utf8_offsets_exit_3_naming_the_file(tiny_flight, tmp_path):
    p = tiny_flight / "offsets.csv"
    p.write_bytes(p.read_bytes() + b"2,left,1\xe9,2\n")
    r, _ = detect(tiny_flight, tmp_path)
    assert r.exit_code == 3, r.output
    lines = errors(r)
    assert len(lines) == 1 and "offsets.csv: not a readable CSV (not UTF-8 text" in lines[0]


def test_opencv_decode_log_does_not_leak(tiny_flight, tmp_path):
    # compression 7 made OpenCV log "[ERROR:0@...] imdecode_ ..." on the process's stderr
    # (a subprocess, to see C-level output); now one line names the file and the problem
    raw_bmp(tiny_flight / "left" / "000001.bmp", 300, 300, 8, 7)
    env = {k: v for k, v in os.environ.items() if k != "OPENCV_LOG_LEVEL"}
    p = subprocess.run([sys.executable, "-m", "throwcli", "detect", str(tiny_flight), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, env=env)
    assert p.returncode == 3, p.stderr
    assert "[ERROR" not in p.stderr, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "000001.bmp: unsupported BMP compression 7" in lines[0], lines


def test_decode_is_quiet_even_when_cv2_came_first(tmp_path):
    # cv2 imported before throwcli (so OPENCV_LOG_LEVEL was read without throwcli's default):
    # the decoder still silences OpenCV's log while it decodes
    p = tmp_path / "x.bmp"
    raw_bmp(p, 30, 30, 8, 7)
    code = (
        "import cv2\nfrom pathlib import Path\nfrom throwcli.errors import InputError\n"
        "from throwcli.io.images import decode_grey\n"
        f"p = Path(r'{p}')\n"
        "try:\n    decode_grey(p, p.read_bytes())\nexcept InputError as e:\n    print(e)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "OPENCV_LOG_LEVEL"}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    assert "OpenCV could not decode the image" in r.stdout
    assert "[ERROR" not in r.stderr, r.stderr


# --- 5. detect options -------------------------------------------------------------------------


@pytest.mark.parametrize("args, flag", [
    (["--low", "nan"], "--low"),
    (["--high", "inf"], "--high"),
    (["--trials", "2000000000"], "--trials"),
    (["--trials", "0"], "--trials"),
    (["--light-profile", "0-3:nan:40"], "--light-profile"),
])
def test_bad_detect_option_exit_2_before_loading(tmp_path, args, flag):
    # the flight does not exist: the options are judged first
    r = run("detect", tmp_path / "no_such_flight", *args)
    assert r.exit_code == 2, r.output
    lines = errors(r)
    assert len(lines) == 1 and lines[0].startswith(f"error: {flag} "), lines


@pytest.mark.parametrize("kw, param", [
    (dict(low=float("nan")), "low"),
    (dict(high=float("inf")), "high"),
    (dict(trials=config.RANSAC_MAX_TRIALS + 1), "trials"),
    (dict(trials=True), "trials"),
    (dict(inlier_tol=float("nan")), "inlier_tol"),
    (dict(radius_range=(10.0, float("inf"))), "radius_range"),
    (dict(radius_profile=[(0, 3, 5.0, float("nan"))]), "radius_profile"),
])
def test_check_params_names_the_parameter(kw, param):
    with pytest.raises(ParameterError) as err:
        check_params(DetectParams(**kw))
    assert err.value.param == param
    check_params(DetectParams(trials=config.RANSAC_MAX_TRIALS))  # the limit itself is allowed


# --- 6. other bad inputs found by hand ------------------------------------------------------


def _fifo(p):
    p.unlink()
    os.mkfifo(p)


def _devzero(p):
    p.unlink()
    p.symlink_to("/dev/zero")


def _broken(p):
    p.unlink()
    p.symlink_to(p.parent / "nowhere.bmp")


def _loop(p):
    p.unlink()
    p.symlink_to(p.name)


@pytest.mark.parametrize("edit, status, fragment", [
    (_fifo, "unreadable", "000001.bmp: not a regular file"),
    (_devzero, "unreadable", "000001.bmp: not a regular file"),
    (_broken, "unreadable", "000001.bmp: image file not found"),
    (_loop, "unreadable", "000001.bmp: cannot read image"),
    (lambda p: raw_bmp(p, 300, 300, 8, 7), "unreadable", "unsupported BMP compression 7"),
    (lambda p: raw_bmp(p, 300, 300, 8, 2), "unreadable", "unsupported BMP compression 2 at 8 bits"),
])
def test_odd_image_files_are_a_frame_status(tiny_flight, tmp_path, edit, status, fragment):
    edit(tiny_flight / "left" / "000001.bmp")
    r, tracks = detect(tiny_flight, tmp_path)
    assert_frame_status(r, tracks, 1, status, fragment)


def test_directory_named_like_a_frame_is_ignored(tiny_flight, tmp_path):
    (tiny_flight / "left" / "000007").mkdir()
    r, tracks = detect(tiny_flight, tmp_path)
    assert r.exit_code == 0, r.output
    assert "1 entry ignored" in r.stderr and list(tracks.frame) == [0, 1, 2, 3]


def _offsets(d, extra: str = "", sub: tuple[str, str] | None = None):
    p = d / "offsets.csv"
    text = p.read_text()
    if sub is not None:
        lines = text.splitlines()
        lines = [sub[1] if ln.startswith(sub[0]) else ln for ln in lines]
        text = "\n".join(lines) + "\n"
    p.write_text(text + extra)


@pytest.mark.parametrize("edit, frame, status, fragment", [
    (lambda d: _offsets(d, sub=("2,left,", "2,left,-4,5")), 2, "outside_background", "offset (-4, 5) lies outside the 2048x800 background"),
    (lambda d: _offsets(d, sub=("2,left,", "2,left,1e300,5")), 2, "bad_offsets", "x_offset '1e300' is out of range"),
    (lambda d: _offsets(d, sub=("2,left,", "2,left,2000,700")), 2, "outside_background", "lies outside"),
])
def test_bad_offsets_are_a_frame_status(tiny_flight, tmp_path, edit, frame, status, fragment):
    edit(tiny_flight)
    r, tracks = detect(tiny_flight, tmp_path)
    assert_frame_status(r, tracks, frame, status, fragment)


def test_offsets_row_without_images(tiny_flight, tmp_path):
    _offsets(tiny_flight, extra="9,left,1,2\n9,right,1,2\n")
    r, tracks = detect(tiny_flight, tmp_path)
    assert r.exit_code == 3
    assert errors(r) == [f"error: {tiny_flight / 'left'}: frame 9: no left image"]
    assert tracks.set_index("frame").status[9] == "no_left" and (tracks.status[:4] == "ok").all()


@pytest.mark.parametrize("raw", ["-5", "--5", "1e3", "99999999999"])
def test_offsets_frame_that_is_no_frame_number(tiny_flight, tmp_path, raw):
    _offsets(tiny_flight, extra=f"{raw},left,1,2\n")
    r, _ = detect(tiny_flight, tmp_path)
    assert r.exit_code == 3, r.output
    assert f"offsets.csv: line 10: frame '{raw}' is not a frame number" in errors(r)[0]


def _patched_bmp(tmp_path, edit):
    """An 8-bit 40x30 grey BMP written by throwcli, then edited by ``edit(bytearray)``."""
    img = (np.arange(40 * 30) % 200).astype(np.uint8).reshape(30, 40)
    p = tmp_path / "img.bmp"
    save_grey_bmp(p, img)
    data = bytearray(p.read_bytes())
    data = edit(data) or data
    p.write_bytes(bytes(data))
    return p


@pytest.mark.parametrize("edit, fragment", [
    (lambda d: struct.pack_into("<I", d, 10, 54), "pixel data offset 54 is not between the end of its headers and palette"),
    (lambda d: struct.pack_into("<I", d, 10, 0), "pixel data offset 0"),
    (lambda d: struct.pack_into("<I", d, 14, 54), "invalid BMP header size 54"),
    (lambda d: struct.pack_into("<I", d, 46, 300), "declares 300 palette colours, more than 256"),
    (lambda d: struct.pack_into("<I", d, 46, 13), "indexes past its 13-colour palette"),
    (lambda d: struct.pack_into("<H", d, 28, 4), "the header does not match the file"),
    (lambda d: d[:600] + bytes(200) + d[600:], "but its header says"),
])
def test_bmp_header_that_contradicts_its_file_is_refused(tmp_path, edit, fragment):
    """Headers a decoder would silently misread (found by the fuzz suite): the pixel offset inside
    the headers or palette, an unknown header size, a palette too small for the pixels, a bit
    depth that does not fit the file, bytes inserted into the pixels."""
    p = _patched_bmp(tmp_path, edit)
    with pytest.raises(InputError) as ei:
        load_grey_bmp(p)
    assert fragment in str(ei.value), str(ei.value)


def test_consistent_bmp_still_loads(tmp_path):
    p = _patched_bmp(tmp_path, lambda d: None)
    assert load_grey_bmp(p).shape == (30, 40)

"""Issue 14, calibration files and ``throwcli triangulate``: every bad calibration or pixel
file is exit 3 with one line naming the file (and the line or key), every bad option exit 2,
and nothing in a calibration that is present but unreadable is taken for an absence."""

from __future__ import annotations

import random

import numpy as np
import pandas as pd
import pytest
import scipy.io
from typer.testing import CliRunner

from throwcli import config
from throwcli.camera import Camera, StereoCalibration
from throwcli.cli.app import app
from throwcli.errors import InputError
from throwcli.io.calibration import load_calibration, save_bouguet_mat, save_calibration

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def error_lines(r) -> list[str]:
    return [ln for ln in r.stderr.splitlines() if ln.strip()]


def assert_one_line(r, code: int, *fragments: str) -> str:
    """Exit ``code``, exactly one stderr line, holding every fragment, no OpenCV dump."""
    assert r.exit_code == code, r.output
    lines = error_lines(r)
    assert len(lines) == 1, r.stderr
    for f in fragments:
        assert f in lines[0], lines[0]
    assert "OpenCV(" not in lines[0] and "Assertion" not in lines[0] and "internal error" not in lines[0]
    return lines[0]


def load_error(path) -> str:
    with pytest.raises(InputError) as ei:
        load_calibration(path)
    msg = str(ei.value)
    assert str(path) in msg and "\n" not in msg and "OpenCV(" not in msg, msg
    return msg


@pytest.fixture
def yaml_calib(tmp_path, rig):
    p = tmp_path / "calibration.yaml"
    save_calibration(p, rig)
    return p


def _pixels(tmp_path, rig, n=4):
    rng = np.random.default_rng(0)
    Xl = rig.world_to_left(rng.uniform([0.5, -0.3, 0.8], [1.5, 0.3, 1.2], (n, 3)))
    uvl, uvr = rig.left.project(Xl), rig.right.project(rig.left_to_right(Xl))
    p = tmp_path / "pixels.csv"
    pd.DataFrame({"left_u": uvl[:, 0], "left_v": uvl[:, 1], "right_u": uvr[:, 0], "right_v": uvr[:, 1]}).to_csv(p, index=False)
    return p


def _edit(p, old: str, new: str, count: int = 1):
    text = p.read_text()
    assert old in text
    p.write_text(text.replace(old, new, count))


# --- 1. truncated or malformed FileStorage files -----------------------------------------------


@pytest.mark.parametrize("suffix", [".yaml", ".yml", ".json", ".xml"])
def test_every_truncation_is_an_input_error(tmp_path, rig, suffix):
    good = tmp_path / f"good{suffix}"
    save_calibration(good, rig)
    raw = good.read_bytes()
    bad = tmp_path / f"c{suffix}"
    accepted = 0
    for n in range(0, len(raw), 11):
        bad.write_bytes(raw[:n])
        try:
            c = load_calibration(bad)
        except InputError as exc:
            msg = str(exc)
            assert msg.startswith(str(bad)) and "\n" not in msg and "OpenCV(" not in msg, msg
            continue
        # a cut exactly before T_world_left still parses (no world transform: nothing in the
        # text says there was one); a cut in the trailing whitespace changes nothing
        accepted += 1
        assert c.T_world_left is None or np.allclose(c.T_world_left, rig.T_world_left, atol=1e-9)
    assert accepted <= 4


def test_parse_error_names_line_and_reason_only(tmp_path, yaml_calib):
    raw = yaml_calib.read_text()
    p = tmp_path / "trunc.yaml"
    p.write_text(raw[: raw.index("D1:") - 30])  # inside K1's data list
    r = run("triangulate", p, _pixels(tmp_path, load_calibration(yaml_calib)))
    line = assert_one_line(r, 3, str(p), "line ", "not a readable OpenCV FileStorage file")
    assert "persistence" not in line and "error: (" not in line


def test_truncated_matrix_names_the_key(tmp_path, yaml_calib):
    # cut after "R: ... rows: 3": OpenCV's FileNode.mat() asserted (exit 1) on this
    raw = yaml_calib.read_text()
    cut = raw.index("rows", raw.index("\nR:")) + len("rows: 3")
    p = tmp_path / "c.yaml"
    p.write_text(raw[:cut] + "\n")
    msg = load_error(p)
    assert "'R' has no cols, data" in msg


@pytest.mark.parametrize(
    "old, new, fragment",
    [
        ("   dt: d\n   data: [ 1400.", "   dt: d\n   data: [ \"abc\"", "'K1.data' element 1 is the string 'abc'"),
        ("   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1400.", "   rows: 4\n   cols: 3\n   dt: d\n   data: [ 1400.", "'K1' declares 4x3 but 'data' has 9"),
        ("   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1400.", "   rows: 30000\n   cols: 30000\n   dt: d\n   data: [ 1400.", "'K1.rows'"),
        ("   dt: d\n   data: [ 1400.", "   dt: zz\n   data: [ 1400.", "'K1.dt'"),
        ("   dt: d\n   data: [ 1400.", "   data: [ 1400.", None),  # no dt: the numbers are still numbers
    ],
)
def test_opencv_matrix_nodes_read_strictly(tmp_path, yaml_calib, old, new, fragment):
    _edit(yaml_calib, old, new)
    if fragment is None:
        assert load_calibration(yaml_calib).left.K[0, 0] == 1400.0
    else:
        assert fragment in load_error(yaml_calib)


# --- 2. image size ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "value, fragment",
    [
        (".nan", "'image_width' is nan"),
        ("1e15", f"'image_width' 1e+15 exceeds the maximum image side of {config.MAX_IMAGE_SIDE_PX} px"),
        ("-5", "'image_width' -5 is not positive"),
        ("0", "'image_width' 0 is not positive"),
        ("2048.5", "'image_width' 2048.5 is not a whole number of pixels"),
        ('"2048"', "'image_width' is the string '2048' (quoted numbers?)"),
        ("[2048]", "'image_width' is a list"),
    ],
)
def test_bad_image_width(tmp_path, yaml_calib, value, fragment):
    _edit(yaml_calib, "image_width: 2048", f"image_width: {value}")
    msg = load_error(yaml_calib)
    assert fragment in msg and "line 3" in msg


def test_image_pixels_bounded(tmp_path, yaml_calib):
    side = config.MAX_IMAGE_SIDE_PX
    _edit(yaml_calib, "image_width: 2048", f"image_width: {side}")
    _edit(yaml_calib, "image_height: 800", f"image_height: {side}")
    if side * side > config.MAX_IMAGE_PIXELS:
        assert "exceeds the maximum of" in load_error(yaml_calib)


def test_huge_image_width_blames_the_calibration_not_the_background(tiny_flight, tmp_path):
    _edit(tiny_flight / "calibration.yaml", "image_width: 2048", "image_width: 1e15")
    r = run("detect", tiny_flight, "--out", tmp_path / "out")
    line = assert_one_line(r, 3, "calibration.yaml", "'image_width'")
    assert "background" not in line


# --- 3. Bouguet .mat -------------------------------------------------------------------------


def _bouguet(tmp_path, rig, compress=False, **override):
    p = tmp_path / "good.mat"
    save_bouguet_mat(p, rig)
    m = {k: v for k, v in scipy.io.loadmat(p).items() if not k.startswith("__")}
    for k, v in override.items():
        if v is None:
            m.pop(k)
        else:
            m[k] = v
    out = tmp_path / "Calib_Results_stereo.mat"
    scipy.io.savemat(out, m, do_compression=compress)
    return out


@pytest.mark.parametrize("compress", [False, True])
@pytest.mark.parametrize(
    "override, fragment",
    [
        ({"nx": np.array([[np.nan]])}, "'nx' contains NaN or inf"),
        ({"nx": "2048"}, "'nx' is a string, not a numeric array"),
        ({"ny": np.array([[1e15]])}, "'ny' 1e+15 exceeds the maximum image side"),
        ({"fc_left": "1450"}, "'fc_left' is a string"),
        ({"fc_left": np.array([[np.array([1400.0]), np.array([1400.0])]], dtype=object)}, "'fc_left' is a cell array"),
        ({"fc_right": {"a": 1.0}}, "'fc_right' is a struct"),
        ({"fc_left": np.array([[1400.0 + 1j], [1400.0]])}, "'fc_left' is a complex array"),
        ({"fc_left": np.array([[1400.0, 1400.0, 1.0]])}, "'fc_left' must have 2 element(s), got 1x3"),
        ({"fc_left": np.array([[np.inf], [1400.0]])}, "'fc_left' contains NaN or inf"),
        ({"fc_left": np.array([[-1400.0], [1400.0]])}, "'fc_left' has a non-positive focal length"),
        ({"cc_right": np.array([[1e5], [400.0]])}, "'cc_right' principal point (100000, 400) lies far outside"),
        ({"kc_left": np.zeros((6, 1))}, "'kc_left' must have 4, 5, 8, 12 or 14 element(s), got 6x1"),
        ({"kc_left": np.array([[-0.12], [0.05], [1.4e15], [0.0], [0.0]])}, "'kc_left' distortion cannot be inverted"),
        ({"om": np.array([[np.nan], [0.0], [0.0]])}, "'om' contains NaN or inf"),
        ({"om": np.zeros((2, 1))}, "'om' must have 3 element(s)"),
        ({"T": np.zeros((3, 1))}, "'T' is zero"),
        ({"T": np.zeros((300, 300))}, "'T' "),
        ({"T": None}, "missing 'T'"),
        ({"alpha_c_lefx": np.zeros((1, 1)), "alpha_c_left": None}, "a garbled 'alpha_c_left'"),
        ({"cc_right": np.array([[102], [40]], dtype=np.int8)}, "'cc_right' holds int8 integers, not floating-point numbers"),
        ({"kc_left": np.ones((2, 2))}, "'kc_left' has shape 2x2, not a vector"),
    ],
)
def test_bad_bouguet_fields(tmp_path, rig, compress, override, fragment):
    p = _bouguet(tmp_path, rig, compress, **override)
    assert fragment in load_error(p)


def test_bouguet_bad_nx_on_the_command_line(tmp_path, rig):
    p = _bouguet(tmp_path, rig, nx="abc")
    r = run("triangulate", p, _pixels(tmp_path, rig))
    assert_one_line(r, 3, str(p), "'nx' is a string")


def test_bouguet_integer_sizes_accepted(tmp_path, rig):
    p = _bouguet(tmp_path, rig, nx=np.array([[2048]], dtype=np.int32), ny=np.array([[800]], dtype=np.uint16))
    assert load_calibration(p).image_size == (2048, 800)


def test_bouguet_double_stored_as_uint16_accepted(tmp_path, rig):
    """MATLAB stores an integral double array with a smaller data type; its class decides."""
    import struct

    p = _bouguet(tmp_path, rig)
    raw = p.read_bytes()
    pos = 128
    while True:  # find the fc_left element
        _, n = struct.unpack_from("<II", raw, pos)
        if b"fc_left" in raw[pos : pos + 64]:
            break
        pos += 8 + n
    fx, fy = rig.left.K[0, 0], rig.left.K[1, 1]
    assert fx == int(fx) and fy == int(fy)
    body = (struct.pack("<IIII", 6, 8, 6, 0) + struct.pack("<IIii", 5, 8, 2, 1)  # class double, 2x1
            + struct.pack("<II", 1, 7) + b"fc_left\x00"
            + struct.pack("<II", 4, 4) + struct.pack("<HH", int(fx), int(fy)) + b"\x00" * 4)  # data: uint16
    p.write_bytes(raw[:pos] + struct.pack("<II", 14, len(body)) + body + raw[pos + 8 + n :])
    c = load_calibration(p)
    assert (c.left.K[0, 0], c.left.K[1, 1]) == (fx, fy)


def test_bouguet_compressed_junk_is_never_inflated(tmp_path, rig):
    """200 MB of zeros in a variable throwcli does not read: scipy would inflate it."""
    import resource

    p = _bouguet(tmp_path, rig, compress=True, junk=np.zeros((5000, 5000)))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    assert load_calibration(p).image_size == (2048, 800)
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    assert grown_mb < 50
    bomb = _bouguet(tmp_path, rig, compress=True, T=np.zeros((5000, 5000)))
    assert "'T' holds more than" in load_error(bomb)


def test_bouguet_corrupt_and_truncated(tmp_path, rig):
    p = _bouguet(tmp_path, rig)
    raw = p.read_bytes()
    # a data type byte no MAT file has (scipy's reader crashed on this one)
    at = raw.index(b"kc_right") + 8
    bad = tmp_path / "c.mat"
    bad.write_bytes(raw[:at] + b"W" + raw[at + 1 :])
    assert "is corrupt" in load_error(bad)
    for n in (0, 60, 300, len(raw) - 5):
        bad.write_bytes(raw[:n])
        load_error(bad)
    hdf5 = bytearray(raw)
    hdf5[124:126] = (0x0200).to_bytes(2, "little")
    bad.write_bytes(bytes(hdf5))
    assert "v7.3" in load_error(bad)
    bad.write_bytes(b"not a mat file at all, " * 10)
    assert "not a readable MATLAB .mat file" in load_error(bad)


@pytest.mark.parametrize("fmt, compress", [("4", False), ("5", False), ("5", True)])
def test_bouguet_mutations_never_escape(tmp_path, rig, fmt, compress):
    p = tmp_path / "good.mat"
    save_bouguet_mat(p, rig)
    m = {k: v for k, v in scipy.io.loadmat(p).items() if not k.startswith("__")}
    src = tmp_path / "src.mat"
    scipy.io.savemat(src, m, format=fmt, do_compression=compress)
    raw = src.read_bytes()
    rng = random.Random(7)
    bad = tmp_path / "m.mat"
    for _ in range(150):
        b = bytearray(raw)
        for _ in range(rng.randint(1, 3)):
            pos = rng.randrange(len(b))
            op = rng.random()
            if op < 0.5:
                b[pos] = rng.randrange(256)
            elif op < 0.8:
                del b[pos : pos + rng.randint(1, 8)]
            else:
                b[pos:pos] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 4)))
        bad.write_bytes(bytes(b))
        try:
            load_calibration(bad)
        except InputError as exc:
            assert "\n" not in str(exc)


# --- 4. present but unreadable is not absent ---------------------------------------------------


@pytest.mark.parametrize(
    "garbage, fragment",
    [
        ("abc", "unknown key 'abcT_world_left': a garbled 'T_world_left'?"),
        ("\x00\x00\x00", "NUL byte"),
        ("\x01\x02\x03", "not a readable OpenCV FileStorage file (Invalid character)"),
        ("   ", "not a readable OpenCV FileStorage file (Incorrect indentation)"),
    ],
)
def test_garbage_before_world_transform_is_an_error(tiny_flight, tmp_path, garbage, fragment):
    p = tiny_flight / "calibration.yaml"
    _edit(p, "\nT_world_left:", f"\n{garbage}T_world_left:")
    line_no = p.read_text().split("T_world_left:")[0].count("\n") + 1
    r = run("detect", tiny_flight, "--out", tmp_path / "out")
    # (OpenCV blames the indentation on the line after)
    assert_one_line(r, 3, str(p), fragment, f"line {line_no + (garbage == '   ')}")
    assert not (tmp_path / "out" / "tracks.csv").exists()


def test_non_utf8_bytes_before_world_transform(yaml_calib):
    yaml_calib.write_bytes(yaml_calib.read_bytes().replace(b"\nT_world_left:", b"\n\xff\xfe\xfdT_world_left:"))
    assert "not UTF-8 text (byte 0xff)" in load_error(yaml_calib)


@pytest.mark.parametrize(
    "old, new, fragment",
    [
        ("T_world_left:", "T_world_lefx:", "unknown key 'T_world_lefx'"),
        ("T_world_left:", "t_world_left:", "unknown key 't_world_left'"),
        ("T_world_left:", "calib:\n   T_world_left:", "'T_world_left' is written here but was not read as a top-level key"),
    ],
)
def test_garbled_world_key_is_an_error(yaml_calib, old, new, fragment):
    text = yaml_calib.read_text()
    if "calib:" in new:
        # nest the whole T_world_left block one level down (valid YAML, not a top-level key)
        head, tail = text.split("T_world_left:")
        yaml_calib.write_text(head + "calib:\n   T_world_left:" + tail.replace("\n   ", "\n      "))
    else:
        _edit(yaml_calib, old, new)
    assert fragment in load_error(yaml_calib)


@pytest.mark.parametrize("suffix", [".json", ".xml"])
def test_garbled_world_key_other_formats(tmp_path, rig, suffix):
    p = tmp_path / f"calibration{suffix}"
    save_calibration(p, rig)
    _edit(p, "T_world_left", "abcT_world_left", count=2 if suffix == ".xml" else 1)
    assert "a garbled 'T_world_left'" in load_error(p)


def test_commented_out_world_transform_is_absent(yaml_calib):
    text = yaml_calib.read_text()
    head, tail = text.split("T_world_left:")
    yaml_calib.write_text(head + "\n".join("# " + ln for ln in ("T_world_left:" + tail).splitlines()) + "\n")
    assert load_calibration(yaml_calib).T_world_left is None


def test_duplicate_key(yaml_calib):
    with yaml_calib.open("a") as fh:
        fh.write("image_width: 100\n")
    assert "key 'image_width' appears 2 times" in load_error(yaml_calib)


def test_garbled_required_key_hints(yaml_calib):
    _edit(yaml_calib, "\nK2:", "\nxK2:")
    assert "missing 'K2' (found 'xK2': a garbled key?)" in load_error(yaml_calib)


# --- 5. plausibility -------------------------------------------------------------------------


def _fs(tmp_path, rig, **override):
    calib = {"K1": rig.left.K, "D1": rig.left.D, "K2": rig.right.K, "D2": rig.right.D, "R": rig.R, "T": rig.T, "Tw": rig.T_world_left}
    calib.update(override)
    c = StereoCalibration.__new__(StereoCalibration)  # unvalidated on purpose
    c.image_size, c.R, c.T, c.T_world_left = rig.image_size, np.asarray(calib["R"]), np.asarray(calib["T"]), calib["Tw"]
    c.left, c.right = Camera(calib["K1"], calib["D1"]), Camera(calib["K2"], calib["D2"])
    p = tmp_path / "c.yaml"
    save_calibration(p, c)
    return p


@pytest.mark.parametrize(
    "override, fragment",
    [
        ({"K1": np.array([[1400.0, 0, 9000.0], [0, 1400.0, 400.0], [0, 0, 1]])}, "'K1' principal point (9000, 400) lies far outside the 2048x800 image"),
        ({"K2": np.array([[1400.0, 0, 1024.0], [0, 1400.0, -500.0], [0, 0, 1]])}, "'K2' principal point"),
        ({"K1": np.array([[np.inf, 0, 1024.0], [0, 1400.0, 400.0], [0, 0, 1]])}, "'K1' contains NaN or inf"),
        ({"D1": np.array([-0.12, 0.05, 1.4e15, 0.0, 0.0])}, "'D1' distortion cannot be inverted"),
        ({"D2": np.array([-0.12, 0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 1e15])}, "'D2' distortion cannot be inverted"),
        ({"R": np.eye(3) * 1.001}, "'R' is not a rotation"),
        ({"T": np.zeros(3)}, "'T' is zero"),
        ({"T": np.array([np.nan, 0.0, 0.0])}, "'T' contains NaN or inf"),
        ({"Tw": np.diag([2.0, 1.0, 1.0, 1.0])}, "'T_world_left' rotation part is not a rotation"),
        ({"Tw": np.vstack([np.eye(4)[:3], [0.0, 0.0, 1.0, 1.0]])}, "'T_world_left' last row must be [0, 0, 0, 1]"),
        ({"Tw": np.full((4, 4), np.nan)}, "'T_world_left' contains NaN or inf"),
    ],
)
def test_implausible_calibration(tmp_path, rig, override, fragment):
    p = _fs(tmp_path, rig, **override)
    msg = load_error(p)
    assert fragment in msg and ": line " in msg


def test_strong_but_valid_distortion_accepted(tmp_path, rig):
    # a lens whose polynomial turns over near the corners (fitted on the centre only) is fine
    p = _fs(tmp_path, rig, D1=np.array([-0.5, 0.3, 0.0, 0.0, -0.1]))
    assert load_calibration(p).left.D[0] == -0.5


# --- 6. triangulate's option and pixel file -------------------------------------------------


@pytest.mark.parametrize(
    "value, fragment",
    [
        ("nan,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1", "must be 16 finite numbers; got 'nan'"),
        ("1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,inf", "finite"),
        ("1,2,3", "must have 16 numbers"),
        ("a,b", "must be 16 comma-separated numbers"),
        ("2,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1", "is not a rigid transform: rotation part is not a rotation"),
        ("1,0,0,0,0,1,0,0,0,0,1,0,0,0,1,1", "is not a rigid transform: last row must be [0, 0, 0, 1]"),
    ],
)
def test_world_from_left_option_is_a_usage_error(tmp_path, rig, value, fragment):
    p = _bouguet(tmp_path, rig)
    r = run("triangulate", p, _pixels(tmp_path, rig), "--world-from-left", value)
    line = assert_one_line(r, 2, "--world-from-left", fragment)
    assert str(p) not in line


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("left_u,left_v,right_u,right_v\n", "no pixel rows (only a header)"),
        ("left_u,left_v,right_u\n1,2,3\n", "line 1: missing column(s) right_v"),
        ("left_u,left_v,right_u,right_v\n1000,400,900,400\n1000,abc,900,400\n", "line 3: 'abc' is not a number in column 'left_v'"),
        ("left_u,left_v,right_u,right_v\n1000,400,900,400\n\n1000,1700,900,400\n", "line 4: left pixel (1000, 1700) lies far outside the 2048x800 image"),
        ("left_u,left_v,right_u,right_v\n1000,400,1e300,400\n", "line 2: right pixel (1e+300, 400) lies far outside"),
    ],
)
def test_bad_pixel_files(tmp_path, yaml_calib, text, fragment):
    px = tmp_path / "px.csv"
    px.write_text(text)
    r = run("triangulate", yaml_calib, px)
    assert_one_line(r, 3, str(px), fragment)


def test_pixels_just_outside_the_image_warn(tmp_path, yaml_calib):
    px = tmp_path / "px.csv"
    px.write_text("left_u,left_v,right_u,right_v\n1000,400,900,400\n1000,-20,900,400\n1000,400,2060,1500\n")
    r = run("triangulate", yaml_calib, px, "--out", tmp_path / "o.csv")
    assert r.exit_code == 0, r.output
    lines = error_lines(r)
    assert len(lines) == 1 and lines[0].startswith(f"warning: {px}: 2 row(s)") and "first on line 3" in lines[0]
    assert len(pd.read_csv(tmp_path / "o.csv")) == 3


# --- 7. anything else ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "make, fragment",
    [
        (lambda p: p.write_bytes(b""), "calibration file is empty"),
        (lambda p: p.write_text("\n  \n"), "calibration file is empty"),
        (lambda p: p.write_bytes(bytes(random.Random(1).randrange(256) for _ in range(500))), None),
        (lambda p: p.mkdir(), "is a folder, not a calibration file"),
        (lambda p: p.write_text("%YAML:1.0\n[1, 2, 3]\n"), None),
        (lambda p: p.write_text("%YAML:1.0\nK1: \"1400 0 1024 0 1400 400 0 0 1\"\n"), None),
        (lambda p: p.write_bytes(b"image_width: " + b"9" * (2 << 20)), "too large for a calibration file"),
    ],
)
def test_odd_files_are_one_line(tmp_path, rig, make, fragment):
    p = tmp_path / "calibration.yaml"
    make(p)
    r = run("triangulate", p, _pixels(tmp_path, rig))
    assert_one_line(r, 3, str(p), *([fragment] if fragment else []))


def test_matrices_as_strings(yaml_calib):
    text = yaml_calib.read_text()
    start = text.index("K2:")
    end = text.index("D2:")
    yaml_calib.write_text(text[:start] + 'K2: "1400 0 1024 0 1400 400 0 0 1"\n' + text[end:])
    assert "'K2' is the string" in load_error(yaml_calib)


def test_wrong_extension(tmp_path, yaml_calib, rig):
    p = yaml_calib.rename(tmp_path / "calibration.txt")
    r = run("triangulate", p, _pixels(tmp_path, rig))
    assert_one_line(r, 3, "unsupported calibration format '.txt'")


def test_plain_lists_accepted(yaml_calib, rig):
    text = yaml_calib.read_text()
    start, end = text.index("K1:"), text.index("D1:")
    K = ", ".join(f"{v:.17g}" for v in rig.left.K.ravel())
    yaml_calib.write_text(text[:start] + f"K1: [{K}]\n" + text[end:])
    np.testing.assert_array_equal(load_calibration(yaml_calib).left.K, rig.left.K)


def test_mutated_filestorage_never_escapes(tmp_path, rig):
    rng = random.Random(11)
    for suffix in (".yaml", ".json", ".xml"):
        good = tmp_path / f"g{suffix}"
        save_calibration(good, rig)
        raw = good.read_bytes()
        bad = tmp_path / f"m{suffix}"
        for _ in range(120):
            b = bytearray(raw)
            for _ in range(rng.randint(1, 3)):
                pos = rng.randrange(len(b))
                op = rng.random()
                if op < 0.4:
                    b[pos] = rng.randrange(256)
                elif op < 0.7:
                    del b[pos : pos + rng.randint(1, 4)]
                else:
                    b[pos:pos] = bytes(rng.randrange(32, 127) for _ in range(rng.randint(1, 3)))
            bad.write_bytes(bytes(b))
            try:
                c = load_calibration(bad)
            except InputError as exc:
                assert "\n" not in str(exc) and "OpenCV(" not in str(exc)
                continue
            assert c.T_world_left is not None  # a mutation never silently drops the world frame



# --- found by fuzzing --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "old, new, fragment",
    [
        ("data: [ -0.11,", "data: [ true,", "'D2' holds the boolean 'true', not a number"),
        ("image_width: 2048", "image_width: true", "'image_width' holds the boolean 'true'"),
    ],
)
def test_booleans_are_not_numbers(yaml_calib, old, new, fragment):
    # FileStorage reads true/false as the integers 1 and 0
    _edit(yaml_calib, old, new)
    msg = load_error(yaml_calib)
    assert fragment in msg and "line " in msg


def test_booleans_elsewhere_are_ignored(tmp_path, yaml_calib, rig):
    with yaml_calib.open("a") as fh:
        fh.write("calibrated: true\n")
    assert load_calibration(yaml_calib).image_size == (2048, 800)
    p = tmp_path / "c.json"
    save_calibration(p, rig)
    _edit(p, '"image_width": 2048', '"image_width": false')
    assert "'image_width' holds the boolean 'false'" in load_error(p)


def test_absurd_translations(tmp_path, rig):
    assert "'T' baseline 1e+300 is absurd in any unit" in load_error(_fs(tmp_path, rig, T=np.array([1e300, 0.0, 0.0])))
    Tw = rig.T_world_left.copy()
    Tw[0, 3] = 1e12
    assert "'T_world_left' translation 1e+12 is absurd" in load_error(_fs(tmp_path, rig, Tw=Tw))
    p = _bouguet(tmp_path, rig, T=np.array([[1e300], [0.0], [0.0]]))
    r = run("triangulate", p, _pixels(tmp_path, rig))  # was a ZeroDivisionError, exit 1
    assert_one_line(r, 3, str(p), "'T' baseline")
    r = run("triangulate", p.with_name("good.mat"), _pixels(tmp_path, rig), "--world-from-left",
            "1,0,0,1e300,0,1,0,0,0,0,1,0,0,0,0,1")
    assert_one_line(r, 2, "--world-from-left", "translation 1e+300 is absurd")



@pytest.mark.parametrize("old, new, fragment", [
    ("fx", 1e15, "not between 0 and 100 image widths"),
    ("fx", 1450.0 * 3, "pixels that far from square"),
])
def test_implausible_focal_lengths(tmp_path, rig, old, new, fragment):
    """A garbled focal length (fx = 1e15, or fx three times fy) is an error naming the key."""
    K = rig.left.K.copy()
    K[0, 0] = new
    bad = StereoCalibration(rig.image_size, Camera(K, rig.left.D), rig.right, rig.R, rig.T, rig.T_world_left)
    p = tmp_path / "calibration.yaml"
    save_calibration(p, bad)
    msg = load_error(p)
    assert fragment in msg and "K1" in msg, msg


def test_triangulate_warns_without_a_world_transform(tmp_path, rig):
    """No world transform: only left-camera coordinates, said on stderr (not only in the summary)."""
    bare = StereoCalibration(rig.image_size, rig.left, rig.right, rig.R, rig.T, None)
    p = tmp_path / "calibration.yaml"
    save_calibration(p, bare)
    r = run("triangulate", str(p), str(_pixels(tmp_path, rig)), "--out", str(tmp_path / "pts.csv"))
    assert r.exit_code == 0, r.output
    assert "warning:" in r.stderr and "no world transform" in r.stderr
    assert "xw" not in (tmp_path / "pts.csv").read_text().splitlines()[0]

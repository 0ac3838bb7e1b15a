"""Stereo calibration files: OpenCV FileStorage (.yaml/.yml/.json/.xml) and Bouguet's
``Calib_Results_stereo.mat``; reading validates, writing is atomic.

Reading never trusts a parser's notion of "absent" or of "a number": the FileStorage text is
read strictly by :mod:`throwcli.io.filestorage`, a MAT v5 file by :mod:`throwcli.io.matv5`
(bounded memory), and every value then passes the plausibility checks of
:func:`build_calibration`. Every problem is an :class:`~throwcli.errors.InputError` naming
the file, the line where known, and the key or field.
"""

from __future__ import annotations

import difflib
import io
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from throwcli import config
from throwcli.camera import (
    DISTORTION_LENGTHS,
    SUPPORTED_DIST_LENGTHS,
    Camera,
    StereoCalibration,
    default_model,
    rodrigues,
)
from throwcli.errors import InputError
from throwcli.io import matlab
from throwcli.io.atomic import atomic_path
from throwcli.io.calibration_checks import (  # noqa: F401  (re-exported: the checks of every calibration)
    MAX_TRANSLATION,
    ROTATION_TOL,
    UNITS_M,
    CalibrationOptions,
    rotation_problem,
    transform_problem,
    unit_problems,
)
from throwcli.io.filestorage import (  # noqa: F401  (re-exported: the calibration's vocabulary)
    EXPECTED_KEYS,
    FILESTORAGE_KEYS,
    MAX_CALIBRATION_BYTES,
    MAX_MATRIX_ELEMENTS,
    OPTIONAL_MATRICES,
    REQUIRED_MATRICES,
    FileStorageValues,
    read_calibration_bytes,
    read_filestorage,
)
from throwcli.io.matv5 import MatFormatError, is_mat_v5, read_mat_v5

FILESTORAGE_SUFFIXES = {".yaml", ".yml", ".json", ".xml"}
#: the principal point may lie outside the image by at most this fraction of its size
#: (decentred lenses exist; a point far outside means the wrong image size or a garbled K)
PRINCIPAL_POINT_MARGIN = 0.25
#: focal lengths (px) at most this many image widths (a 100-widths lens sees 0.6 degrees), and
#: fx / fy within this factor of 1 (pixels are square or nearly so)
MAX_FOCAL_WIDTHS = 100.0
MAX_PIXEL_ASPECT = 2.0


def focal_problem(fx: float, fy: float, width: int) -> str | None:
    """Why focal lengths (px) are implausible for an image ``width`` px wide, or None."""
    if not (0 < fx <= MAX_FOCAL_WIDTHS * width and 0 < fy <= MAX_FOCAL_WIDTHS * width):
        return f"focal lengths fx={fx:g}, fy={fy:g} px are not between 0 and {MAX_FOCAL_WIDTHS:g} image widths ({MAX_FOCAL_WIDTHS * width:g} px)"
    if not 1.0 / MAX_PIXEL_ASPECT <= fx / fy <= MAX_PIXEL_ASPECT:
        return f"fx / fy = {fx / fy:.3g} (fx={fx:g}, fy={fy:g}): pixels that far from square mean a garbled camera matrix"
    return None
#: the lens model must invert to within this (px) ...
LENS_CHECK_TOL_PX = 0.5
#: ... at points this fraction of the way from the image centre to its corners and edges
LENS_CHECK_REACH = 0.5
#: a Bouguet file also holds the calibration's images' corners and extrinsics
MAX_MAT_BYTES = 16 << 20
# largest inflated size of one Bouguet field (its header and at most 14 doubles)
_MAX_MAT_FIELD_BYTES = 4096

#: Bouguet fields: name -> allowed element counts (None: any of SUPPORTED_DIST_LENGTHS)
BOUGUET_FIELDS: dict[str, tuple[int, ...] | None] = {
    "fc_left": (2,), "cc_left": (2,), "kc_left": None, "alpha_c_left": (1,),
    "fc_right": (2,), "cc_right": (2,), "kc_right": None, "alpha_c_right": (1,),
    "om": (3,), "T": (3,), "nx": (1,), "ny": (1,),
}
_BOUGUET_OPTIONAL = {"alpha_c_left", "alpha_c_right"}
# the FileStorage keys the Bouguet fields become, for messages
_BOUGUET_NAMES = {
    "image_width": "nx", "image_height": "ny", "K1": "fc_left/cc_left", "K2": "fc_right/cc_right",
    "D1": "kc_left", "D2": "kc_right", "R": "om",
}

Locate = Callable[[str], "str | None"]
#: relative tolerance of the rectification (P2's and Q's baseline against |T|, R2 R R1^T = I)
RECTIFICATION_TOL = 1e-3


def _is_camchain(path: Path) -> bool:
    from throwcli.io.containers.kalibr import is_camchain

    return is_camchain(path)


def load_calibration(
    path: str | Path | Sequence[str | Path],
    world_from_left: np.ndarray | None = None,
    *,
    units: str | None = None,
    distortion_model: str | None = None,
    settings_path: Path | None = None,
) -> StereoCalibration:
    """Read and validate a stereo calibration.

    Parameters
    ----------
    path : path-like, or a sequence of them
        OpenCV FileStorage file (throwcli's keys or OpenCV's sample's ``M1``, ``D1``, ...),
        Bouguet ``Calib_Results_stereo.mat``, or MATLAB ``stereoParameters`` exported with
        ``toStruct`` (``.mat`` or ``.json``, :mod:`throwcli.io.matlab`). Several FileStorage
        files (OpenCV's ``intrinsics.yml`` and ``extrinsics.yml``) are merged; a key may
        appear in only one of them.
    world_from_left : (4, 4) array, optional
        World transform (metres) to use when the file has none (Bouguet files never do); one
        in the file wins over nothing, this argument wins over the file. Callers check it
        first (:func:`transform_problem`) to blame its own source; here a bad one is blamed
        on the calibration file.
    units : {"m", "cm", "mm"}, optional
        The file's translation unit (flight.toml ``calibration_units``) where the file does
        not say; a file that says otherwise is an error. Translations are converted to
        metres; without any declaration they are taken as they are (metres).
    distortion_model : str, optional
        One of :data:`throwcli.camera.DISTORTION_MODELS` (flight.toml), where the file does
        not say.
    settings_path : Path, optional
        Where ``units`` and ``distortion_model`` came from (flight.toml), for messages.

    Returns
    -------
    StereoCalibration
        Its ``warnings`` hold the unit plausibility warnings (:func:`unit_problems`).

    Raises
    ------
    InputError
        Missing file, unreadable content, or parameters that fail validation; the message
        names the file, the line where known, and the key.
    """
    paths = [Path(p) for p in ([path] if isinstance(path, (str, Path)) else path)]
    if not paths:
        raise InputError(settings_path, "no calibration file named")
    for p in paths:
        if p.is_dir():
            raise InputError(p, "is a folder, not a calibration file")
        if not p.is_file():
            raise InputError(p, "calibration file not found")
    opts = CalibrationOptions(units, distortion_model, settings_path)
    suffixes = {p.suffix.lower() for p in paths}
    first = paths[0]
    if len(paths) > 1 and not suffixes <= FILESTORAGE_SUFFIXES:
        raise InputError(first, "only OpenCV FileStorage files (.yaml, .yml, .json, .xml) can be combined into one calibration")
    suffix = first.suffix.lower()
    if suffix == ".mat" and matlab.is_matlab_mat(first):
        calib = _load_matlab(first, matlab.read_matlab_mat(first), opts)
    elif suffix == ".mat":
        calib = _load_bouguet(first, opts)
    elif suffix == ".json" and len(paths) == 1 and matlab.is_matlab_json(first):
        calib = _load_matlab(first, matlab.read_matlab_json(first), opts)
    elif len(paths) == 1 and _is_camchain(first):  # Kalibr camchain.yaml (metres)
        from throwcli.io.containers.kalibr import read_camchain

        calib = build_calibration(first, **read_camchain(first))
    elif suffix in FILESTORAGE_SUFFIXES:
        calib = _load_filestorage(paths, opts)
    else:
        raise InputError(first, f"unsupported calibration format '{suffix}' (use .yaml, .yml, .json, .xml or .mat)")
    if world_from_left is not None:
        calib.T_world_left = _check_transform(first, "world_from_left", np.asarray(world_from_left, dtype=np.float64))
    calib.source = first
    calib.warnings = [f"{first}: {w}" for w in unit_problems(calib)]
    return calib


# --- plausibility ------------------------------------------------------------------------


def _no_line(key: str) -> str | None:
    return None


def _check_finite(path: Path, key: str, a: np.ndarray, locate: Locate = _no_line) -> None:
    if not np.all(np.isfinite(a)):
        raise InputError(path, f"'{key}' contains NaN or inf", locate(key))


def _check_K(path: Path, key: str, K: np.ndarray, size: tuple[int, int], locate: Locate = _no_line,
             estimated: bool = False) -> np.ndarray:
    where = locate(key)
    if K.size != 9:
        raise InputError(path, f"'{key}' must be 3x3, got {K.size} elements", where)
    K = K.reshape(3, 3)
    _check_finite(path, key, K, locate)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(path, f"'{key}' has a non-positive focal length (fx={K[0, 0]:g}, fy={K[1, 1]:g})", where)
    if not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0 or abs(np.linalg.det(K)) < 1e-12:
        raise InputError(path, f"'{key}' is singular or not an upper-triangular camera matrix", where)
    w, h = size
    problem = focal_problem(float(K[0, 0]), float(K[1, 1]), w)
    if problem is not None:
        raise InputError(path, f"'{key}': {problem}" + (" (image width estimated from the principal point)" if estimated else ""), where)
    cx, cy = K[0, 2], K[1, 2]
    mx, my = PRINCIPAL_POINT_MARGIN * w, PRINCIPAL_POINT_MARGIN * h
    if not (-mx <= cx <= w + mx and -my <= cy <= h + my):
        raise InputError(
            path,
            f"'{key}' principal point ({cx:g}, {cy:g}) lies far outside the {w}x{h} image "
            f"(more than {PRINCIPAL_POINT_MARGIN:.0%} of its size): wrong image size or camera matrix?"
            + (" (the size is estimated from the principal points: the file has no image_width, image_height)" if estimated else ""),
            where,
        )
    return K


def _check_D(path: Path, key: str, D: np.ndarray, locate: Locate = _no_line, model: str | None = None,
             pinhole: bool = False) -> tuple[np.ndarray, str]:
    """D's count against the lens model (``pinhole``: the format knows no other, Bouguet)."""
    D = D.ravel()
    where = locate(key)
    if model is None:
        if D.size == 4 and not pinhole:
            # plumb_bob's k1, k2, p1, p2 or fisheye's k1..k4: the numbers do not tell
            raise InputError(path, f"'{key}' has 4 coefficients: plumb_bob (k1, k2, p1, p2) or fisheye (k1, k2, k3, k4)? "
                                   "Set distortion_model in the calibration file or flight.toml", where)
        if D.size not in SUPPORTED_DIST_LENGTHS:
            raise InputError(path, f"'{key}' has {D.size} coefficients; supported: 4, 5, 8, 12 or 14", where)
        model = default_model(D.size)
    elif D.size not in DISTORTION_LENGTHS[model]:
        want = " or ".join(map(str, DISTORTION_LENGTHS[model]))
        raise InputError(path, f"'{key}' has {D.size} coefficients; distortion_model {model} has {want}", where)
    _check_finite(path, key, D, locate)
    return D, model


def _check_rotation(path: Path, key: str, R: np.ndarray, locate: Locate = _no_line) -> np.ndarray:
    problem = rotation_problem(R)
    if problem is not None:
        raise InputError(path, f"'{key}' {problem}", locate(key))
    return np.asarray(R, dtype=np.float64).reshape(3, 3)


def _check_transform(path: Path, key: str, M: np.ndarray, locate: Locate = _no_line) -> np.ndarray:
    problem = transform_problem(M)
    if problem is not None:
        raise InputError(path, f"'{key}' {problem}", locate(key))
    return np.asarray(M, dtype=np.float64).reshape(4, 4)


def _check_size(path: Path | None, size, keys: tuple[str, str], locate: Locate = _no_line) -> tuple[int, int]:
    out = []
    for key, v in zip(keys, size):
        where = locate(key)
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise InputError(path, f"'{key}' must be a whole number of pixels, got {v!r}", where)
        v = float(v)
        if not np.isfinite(v):
            raise InputError(path, f"'{key}' is {v}, not a number of pixels", where)
        if v != np.floor(v):
            raise InputError(path, f"'{key}' {v:g} is not a whole number of pixels", where)
        if v <= 0:
            raise InputError(path, f"'{key}' {v:g} is not positive", where)
        if v > config.MAX_IMAGE_SIDE_PX:
            raise InputError(path, f"'{key}' {v:g} exceeds the maximum image side of {config.MAX_IMAGE_SIDE_PX} px", where)
        out.append(int(v))
    if out[0] * out[1] > config.MAX_IMAGE_PIXELS:
        raise InputError(
            path, f"image size {out[0]}x{out[1]} exceeds the maximum of {config.MAX_IMAGE_PIXELS} pixels", locate(keys[0])
        )
    return out[0], out[1]


def _check_lens(path: Path | None, key: str, cam: Camera, size: tuple[int, int], where: str | None) -> None:
    """The distortion model must be invertible over the image's central region.

    Garbled coefficients (a merged number, 1e15 in p1) still pass the count and finiteness
    checks but make undistortion diverge, so every triangulated point would be wrong.
    """
    w, h = size
    centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    grid = np.array([[x, y] for x in (0.0, (w - 1) / 2.0, w - 1.0) for y in (0.0, (h - 1) / 2.0, h - 1.0)])
    # half-way to the corners and edges: a real lens model is valid there even when its
    # polynomial turns over near the corners (fitted on the central region only)
    uv = centre + LENS_CHECK_REACH * (grid - centre)
    err = cam.round_trip_error(uv)
    bad = ~(err <= LENS_CHECK_TOL_PX)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        off = "NaN" if not np.isfinite(err[i]) else f"{err[i]:.3g} px"
        raise InputError(
            path,
            f"'{key}' distortion cannot be inverted at pixel ({uv[i, 0]:.0f}, {uv[i, 1]:.0f}) "
            f"(round trip off by {off}): garbled or extreme coefficients",
            where,
        )


def estimate_image_size(K1: np.ndarray, K2: np.ndarray) -> tuple[int, int]:
    """A camera frame centred on the principal points, ``(2 cx + 1, 2 cy + 1)`` (the larger of
    the two cameras), for the checks of a calibration that gives no image size."""
    out = []
    for j in (2, 5):
        v = max(float(np.asarray(K).ravel()[j]) for K in (K1, K2))
        out.append(int(min(max(round(2.0 * v) + 1, 1), config.MAX_IMAGE_SIDE_PX)) if np.isfinite(v) else 1)
    return out[0], out[1]


def build_calibration(
    path, size, K1, D1, K2, D2, R, T, T_world_left, *,
    names: dict[str, str] | None = None, locate: Locate | None = None,
    distortion_model: str | None = None, units: str | None = None, rectification: dict | None = None,
    path_of: Callable[[str], Path] | None = None, pinhole: bool = False,
) -> StereoCalibration:
    """Validate raw arrays and assemble a :class:`StereoCalibration`.

    Parameters
    ----------
    path : path-like or None
        The file the values came from (named in messages).
    size : (width, height) or None
        Whole numbers of pixels, at most :data:`config.MAX_IMAGE_SIDE_PX` each and
        :data:`config.MAX_IMAGE_PIXELS` together; None: estimated from the principal
        points (:func:`estimate_image_size`) and marked unknown.
    K1, D1, K2, D2, R, T, T_world_left : array_like (T_world_left may be None)
        As in the FileStorage layout (``docs/formats.md``).
    names : dict, optional
        The file's own names for these keys, for messages (``{"D1": "kc_left", ...}`` for a
        Bouguet file); a key not in it is named as above (``image_width`` and
        ``image_height`` for the size).
    locate : callable, optional
        ``locate(key)`` -> ``"line N"`` or None, for messages.
    distortion_model : str, optional
        One of :data:`throwcli.camera.DISTORTION_MODELS` for both cameras; None: from D's
        length, except that 4 coefficients are refused (plumb_bob or fisheye?) unless
        ``pinhole``.
    units : {"m", "cm", "mm"}, optional
        The unit of T, T_world_left and the rectification's baselines; converted to metres.
    rectification : dict, optional
        ``R1``, ``R2``, ``P1``, ``P2``, ``Q`` (any of them), checked against R and T.
    path_of : callable, optional
        ``path_of(key)`` -> the file holding ``key`` (calibrations merged from several files).
    pinhole : bool
        The format has pinhole lenses only (Bouguet, MATLAB): 4 coefficients are plumb_bob.

    Returns
    -------
    StereoCalibration

    Raises
    ------
    InputError
        The first check that fails, naming the key.
    """
    path = Path(path) if path is not None else None
    nm = names or {}
    base = locate or _no_line

    def n(key: str) -> str:
        return nm.get(key, key)

    def loc(name: str) -> str | None:
        inverse = {v: k for k, v in nm.items()}
        return base(inverse.get(name, name))

    def at(key: str) -> Path | None:
        return path_of(key) if path_of is not None else path

    # huge finite values (1e200) overflow in the checks: they fail them, quietly
    with np.errstate(all="ignore"):
        return _build(path, size, K1, D1, K2, D2, R, T, T_world_left, n, loc, at,
                      distortion_model, units, rectification or {}, pinhole)


def _build(path, size, K1, D1, K2, D2, R, T, T_world_left, n: Callable[[str], str], loc: Locate,
           at: Callable[[str], Path | None], model, units, rect: dict, pinhole: bool) -> StereoCalibration:
    known = size is not None
    K1 = np.asarray(K1, dtype=np.float64)
    K2 = np.asarray(K2, dtype=np.float64)
    if known:
        size = _check_size(at("image_width"), size, (n("image_width"), n("image_height")), loc)
    else:
        for key, K in (("K1", K1), ("K2", K2)):
            if K.size != 9:
                raise InputError(at(key), f"'{n(key)}' must be 3x3, got {K.size} elements", loc(n(key)))
            _check_finite(at(key), n(key), K, loc)
        size = estimate_image_size(K1, K2)
    K1 = _check_K(at("K1"), n("K1"), K1, size, loc, not known)
    K2 = _check_K(at("K2"), n("K2"), K2, size, loc, not known)
    D1, model1 = _check_D(at("D1"), n("D1"), np.asarray(D1, dtype=np.float64), loc, model, pinhole)
    D2, model2 = _check_D(at("D2"), n("D2"), np.asarray(D2, dtype=np.float64), loc, model, pinhole)
    R = _check_rotation(at("R"), n("R"), np.asarray(R, dtype=np.float64), loc)
    T = np.asarray(T, dtype=np.float64).ravel()
    tp = at("T")
    if T.size != 3:
        raise InputError(tp, f"'{n('T')}' must have 3 elements, got {T.size}", loc(n("T")))
    _check_finite(tp, n("T"), T, loc)
    if not np.any(T):
        raise InputError(tp, f"'{n('T')}' is zero: the cameras have no baseline", loc(n("T")))
    if np.abs(T).max() > MAX_TRANSLATION:
        raise InputError(
            tp, f"'{n('T')}' baseline {np.abs(T).max():g} is absurd in any unit (at most {MAX_TRANSLATION:g})", loc(n("T"))
        )
    Tw = None
    if T_world_left is not None:
        Tw = _check_transform(at("T_world_left"), n("T_world_left"), np.asarray(T_world_left, dtype=np.float64), loc)
    rect = {k: _check_rect_matrix(at(k), n(k), k, np.asarray(v, dtype=np.float64), loc) for k, v in rect.items() if v is not None}
    _check_rectification(at, n, loc, rect, R, T)
    scale = UNITS_M[units] if units is not None else 1.0
    if scale != 1.0:
        T = T * scale
        if Tw is not None:
            Tw = Tw.copy()
            Tw[:3, 3] *= scale
        for k in ("P1", "P2"):
            if k in rect:
                rect[k][:, 3] *= scale
        if "Q" in rect:
            rect["Q"][3, 2:] /= scale
    left, right = Camera(K1, D1, model1), Camera(K2, D2, model2)
    _check_lens(at("D1"), n("D1"), left, size, loc(n("D1")))
    _check_lens(at("D2"), n("D2"), right, size, loc(n("D2")))
    return StereoCalibration(image_size=size, left=left, right=right, R=R, T=T, T_world_left=Tw, source=path,
                             image_size_known=known, rectification=rect or None, units=units or "m")


_RECT_SHAPES = {"R1": (3, 3), "R2": (3, 3), "P1": (3, 4), "P2": (3, 4), "Q": (4, 4)}


def _check_rect_matrix(path: Path | None, name: str, key: str, a: np.ndarray, locate: Locate) -> np.ndarray:
    shape = _RECT_SHAPES[key]
    if a.size != shape[0] * shape[1]:
        raise InputError(path, f"'{name}' must be {shape[0]}x{shape[1]}, got {a.size} elements", locate(name))
    _check_finite(path, name, a, locate)
    if key in ("R1", "R2"):
        return _check_rotation(path, name, a, locate)
    return a.reshape(shape).copy()


def _check_rectification(at, n, loc: Locate, rect: dict, R: np.ndarray, T: np.ndarray) -> None:
    """OpenCV's rectification must describe this R and T: ``R2 R R1^T = I``, and the
    baseline P2 and Q encode equal to |T| (a file mixing two calibrations, or two units)."""
    tol = RECTIFICATION_TOL
    if "R1" in rect and "R2" in rect:
        dev = float(np.abs(rect["R2"] @ R @ rect["R1"].T - np.eye(3)).max())
        if dev > 10 * tol:
            raise InputError(at("R2"), f"'{n('R2')}' and '{n('R1')}' do not rectify this R (max |R2 R R1^T - I| = {dev:.2g}): "
                                       "from another calibration?", loc(n("R2")))
    B = float(np.linalg.norm(T))
    if "P2" in rect:
        P = rect["P2"]
        b = float(np.hypot(P[0, 3] / P[0, 0], P[1, 3] / P[1, 1])) if P[0, 0] and P[1, 1] else np.nan
        if not abs(b - B) <= tol * B:
            raise InputError(at("P2"), f"'{n('P2')}' holds a baseline of {b:.6g} (P2[0,3] / P2[0,0]), T one of {B:.6g}: "
                                       "from another calibration, or in other units?", loc(n("P2")))
    if "Q" in rect:
        q = rect["Q"][3, 2]
        b = abs(1.0 / q) if q else np.inf
        if not abs(b - B) <= tol * B:
            raise InputError(at("Q"), f"'{n('Q')}' holds a baseline of {b:.6g} (1 / Q[3,2]), T one of {B:.6g}: "
                                      "from another calibration, or in other units?", loc(n("Q")))


def apply_image_size(calib: StereoCalibration, size: tuple[int, int], source: Path | None, what: str) -> None:
    """Give a calibration without an image size the flight's, and check it against it.

    Parameters
    ----------
    calib : StereoCalibration
        Read from a file without ``image_width`` and ``image_height``.
    size : (width, height)
    source : Path
        Where the size came from (flight.toml, a background image, a frame), for messages.
    what : str
        How to say it (``"flight.toml image_size"``).

    Raises
    ------
    InputError
        The principal points, focal lengths or lens models do not fit the size (naming the
        calibration and ``what``).
    """
    path = calib.source
    size = _check_size(source, size, ("image_size width", "image_size height"))
    try:
        with np.errstate(all="ignore"):
            for key, cam in (("K1", calib.left), ("K2", calib.right)):
                _check_K(path, key, cam.K, size)
            for key, cam in (("D1", calib.left), ("D2", calib.right)):
                _check_lens(path, key, cam, size, None)
    except InputError as exc:
        raise InputError(path, f"{exc.problem} (image size {size[0]}x{size[1]} from {what})", exc.where) from None
    calib.image_size = size
    calib.image_size_known = True


# --- OpenCV FileStorage ------------------------------------------------------------------


def _load_filestorage(paths: list[Path], opts: CalibrationOptions) -> StereoCalibration:
    parts = [(p, read_filestorage(p, partial=len(paths) > 1)) for p in paths]
    first, v0 = parts[0]
    if len(parts) == 1:
        v, owner = v0, {}
    else:
        v, owner = _merge(parts)
    missing = [k for k in REQUIRED_MATRICES if v.mats.get(k) is None]
    if missing:
        files = ", ".join(p.name for p, _ in parts)
        raise InputError(first, f"missing {', '.join(repr(k) for k in missing)} in {files}; expected keys: {EXPECTED_KEYS}")

    def path_of(key: str) -> Path:
        return owner.get(key, first)

    def locate(key: str) -> str | None:
        vals = dict(parts).get(path_of(key.split(" ")[0]), v0)
        return vals.locate(key)

    texts = v.texts or {}
    units, model = (opts.resolve(path_of(k), k, texts.get(k), locate(k)) for k in ("calibration_units", "distortion_model"))
    m = v.mats
    rect = {k: m.get(k) for k in OPTIONAL_MATRICES if k != "T_world_left"}
    return build_calibration(
        first, v.size, m["K1"], m["D1"], m["K2"], m["D2"], m["R"], m["T"], m.get("T_world_left"), locate=locate,
        names=v.names, distortion_model=model, units=units, rectification=rect, path_of=path_of,
    )


def _merge(parts: list[tuple[Path, FileStorageValues]]) -> tuple[FileStorageValues, dict[str, Path]]:
    """One set of values from several files; a key in two of them is an error."""
    owner: dict[str, Path] = {}
    mats: dict = {}
    texts: dict = {}
    names: dict = {}
    size = None
    for p, v in parts:
        found = [("image_width", v.size)] + list(v.mats.items()) + list((v.texts or {}).items())
        for key, val in found:
            if val is None:
                continue
            if key in owner:
                raise InputError(p, f"'{(v.names or {}).get(key, key)}' is also in {owner[key]} (a key may appear in only one calibration file)",
                                 v.locate(key))
            owner[key] = p
            if key == "image_width":
                owner["image_height"] = p
                size = val
            elif key in (v.texts or {}):
                texts[key] = val
            else:
                mats[key] = val
        names.update(v.names or {})
    return FileStorageValues(size, mats, lambda key: None, texts, names), owner


def _load_matlab(path: Path, v: matlab.StereoValues, opts: CalibrationOptions) -> StereoCalibration:
    units = opts.resolve(path, "calibration_units", v.units, "CameraParameters1.WorldUnits")
    return build_calibration(path, v.size, v.K1, v.D1, v.K2, v.D2, v.R, v.T, None, names=v.names,
                             distortion_model=opts.model, units=units, pinhole=True)


# --- Bouguet .mat ------------------------------------------------------------------------


def _mat_error(path: Path, exc: BaseException) -> InputError:
    if isinstance(exc, NotImplementedError):
        return InputError(path, "MATLAB v7.3 (HDF5) .mat files are not supported; save with -v7")
    first = " ".join(str(exc).split())[:80]
    return InputError(path, f"not a readable MATLAB .mat file ({type(exc).__name__}{': ' + first if first else ''})")


_KIND_NAMES = {"U": "a string", "S": "a string", "O": "a cell array", "V": "a struct", "b": "a logical array", "c": "a complex array"}


def _mat_field(path: Path, m: dict, key: str) -> np.ndarray | None:
    """One Bouguet field as a flat float64 array, its type, size and values checked."""
    if key not in m:
        if key in _BOUGUET_OPTIONAL:
            return None
        raise InputError(path, f"missing '{key}'")
    v = m[key]
    if isinstance(v, str):  # what the MAT v5 reader found instead of numbers
        raise InputError(path, f"'{key}' {v}")
    if not isinstance(v, np.ndarray):
        raise InputError(path, f"'{key}' is a {type(v).__name__}, not a numeric array")
    if v.dtype.kind not in "fiu":
        raise InputError(path, f"'{key}' is {_KIND_NAMES.get(v.dtype.kind, f'of type {v.dtype}')}, not a numeric array")
    if v.dtype.kind != "f" and key not in ("nx", "ny"):
        # Bouguet's toolbox writes doubles: an integer array is a converted or damaged file
        raise InputError(path, f"'{key}' holds {v.dtype} integers, not floating-point numbers")
    if sum(d > 1 for d in v.shape) > 1:
        raise InputError(path, f"'{key}' has shape {'x'.join(map(str, v.shape))}, not a vector")
    a = v.astype(np.float64).ravel()
    sizes = BOUGUET_FIELDS[key] or SUPPORTED_DIST_LENGTHS
    if a.size not in sizes:
        shape = "x".join(str(d) for d in v.shape) or "scalar"
        want = ", ".join(str(s) for s in sizes[:-1]) + (" or " if len(sizes) > 1 else "") + str(sizes[-1])
        raise InputError(path, f"'{key}' must have {want} element(s), got {shape}")
    _check_finite(path, key, a)
    return a


def _read_mat_v5(path: Path, raw: bytes) -> dict[str, np.ndarray | str] | None:
    """The Bouguet fields of a MAT v5 file (see :mod:`throwcli.io.matv5`); None if not v5."""
    if len(raw) < 128:
        # even MAT v4, 20 header bytes per variable, needs more for a dozen fields
        raise InputError(path, "not a readable MATLAB .mat file (shorter than a MAT file header: truncated?)")
    if not is_mat_v5(raw):
        return None  # MAT v4 (uncompressed: bounded by the file size) or not a .mat at all
    try:
        out, names = read_mat_v5(raw, BOUGUET_FIELDS, MAX_MATRIX_ELEMENTS, _MAX_MAT_FIELD_BYTES)
    except MatFormatError as exc:
        raise InputError(path, exc.problem) from None
    for key in _BOUGUET_OPTIONAL - set(out):
        # an optional field's absence is quiet, so a look-alike of it is an error
        close = [k for k in names if k not in BOUGUET_FIELDS and difflib.SequenceMatcher(None, k.lower(), key).ratio() >= 0.8]
        if close:
            raise InputError(path, f"unknown variable '{close[0]}': a garbled '{key}'? (fix or remove it)")
    return out


def _load_bouguet(path: Path, opts: CalibrationOptions) -> StereoCalibration:
    import warnings

    import scipy.io

    raw = read_calibration_bytes(path, MAX_MAT_BYTES)
    m = _read_mat_v5(path, raw)
    if m is None:
        try:
            with warnings.catch_warnings():
                # scipy warns "returned data may be corrupt" and goes on: not here
                warnings.simplefilter("error")
                m = scipy.io.loadmat(io.BytesIO(raw), variable_names=list(BOUGUET_FIELDS))
        except MemoryError:
            raise InputError(path, "not a readable MATLAB .mat file (declares more data than it holds)") from None
        except Exception as exc:  # scipy raises many types (ValueError, TypeError, OSError, ...) for corrupt files
            raise _mat_error(path, exc) from None

    f = {key: _mat_field(path, m, key) for key in BOUGUET_FIELDS}
    size = _check_size(path, (f["nx"][0], f["ny"][0]), ("nx", "ny"))
    cams = []
    for side in ("left", "right"):
        fc, cc, kc = f[f"fc_{side}"], f[f"cc_{side}"], f[f"kc_{side}"]
        alpha = f[f"alpha_c_{side}"]
        alpha = np.zeros(1) if alpha is None else alpha
        # the camera-matrix checks in Bouguet's terms, so messages name his fields
        if fc[0] <= 0 or fc[1] <= 0:
            raise InputError(path, f"'fc_{side}' has a non-positive focal length (fx={fc[0]:g}, fy={fc[1]:g})")
        problem = focal_problem(float(fc[0]), float(fc[1]), size[0])
        if problem is not None:
            raise InputError(path, f"'fc_{side}': {problem}")
        with np.errstate(over="ignore"):
            K = np.array([[fc[0], fc[0] * alpha[0], cc[0]], [0.0, fc[1], cc[1]], [0.0, 0.0, 1.0]])
        if not np.all(np.isfinite(K)):
            raise InputError(path, f"'alpha_c_{side}' makes the skew fc * alpha_c overflow")
        try:
            _check_K(path, "K", K, size)
        except InputError as exc:
            raise InputError(path, exc.problem.replace("'K'", f"'cc_{side}'")) from None
        cams.append((K, kc))
    R = rodrigues(f["om"])
    # Bouguet's toolbox calibrates pinhole lenses; its translations are in the unit of the
    # calibration target's squares, which the file does not record (flight.toml may say)
    return build_calibration(
        path, size, cams[0][0], cams[0][1], cams[1][0], cams[1][1], R, f["T"], None, names=_BOUGUET_NAMES,
        distortion_model=opts.model, units=opts.units, pinhole=True,
    )


# --- writing -----------------------------------------------------------------------------


def save_calibration(path: str | Path, calib: StereoCalibration) -> None:
    """Write a calibration as OpenCV FileStorage (format from the suffix), atomically.

    Parameters
    ----------
    path : path-like
        ``.yaml``/``.yml``, ``.json`` or ``.xml``.
    calib : StereoCalibration
    """
    import cv2

    path = Path(path)
    with atomic_path(path) as tmp:
        # FileStorage picks its format from the name, so the temporary keeps the suffix.
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE | _fs_format(path.suffix))
        fs.write("image_width", int(calib.image_size[0]))
        fs.write("image_height", int(calib.image_size[1]))
        fs.write("K1", calib.left.K)
        fs.write("D1", calib.left.D.reshape(1, -1))
        fs.write("K2", calib.right.K)
        fs.write("D2", calib.right.D.reshape(1, -1))
        fs.write("R", calib.R)
        fs.write("T", calib.T.reshape(3, 1))
        if calib.T_world_left is not None:
            fs.write("T_world_left", calib.T_world_left)
        model = _saved_model(calib)
        if model is not None:
            fs.write("distortion_model", model)
        fs.release()


def _saved_model(calib: StereoCalibration) -> str | None:
    # written where the coefficient count does not say it (4 coefficients, or fisheye)
    cams = (calib.left, calib.right)
    if not any(c.D.size == 4 or c.model != default_model(c.D.size) for c in cams):
        return None
    models = {c.model for c in cams}
    if len(models) > 1:
        raise ValueError(f"cameras with different lens models ({', '.join(sorted(models))}) cannot be written as one distortion_model")
    return models.pop()


def _fs_format(suffix: str) -> int:
    import cv2

    return {
        ".json": cv2.FILE_STORAGE_FORMAT_JSON,
        ".xml": cv2.FILE_STORAGE_FORMAT_XML,
    }.get(suffix.lower(), cv2.FILE_STORAGE_FORMAT_YAML)


def save_bouguet_mat(path: str | Path, calib: StereoCalibration) -> None:
    """Write a calibration in Bouguet's ``Calib_Results_stereo.mat`` layout (5-coefficient kc).

    Parameters
    ----------
    path : path-like
    calib : StereoCalibration
    """
    import cv2
    import scipy.io

    out = {}
    for side, cam in (("left", calib.left), ("right", calib.right)):
        K = cam.K
        kc = np.zeros(5)
        kc[: min(5, cam.D.size)] = cam.D[:5]
        out[f"fc_{side}"] = np.array([[K[0, 0]], [K[1, 1]]])
        out[f"cc_{side}"] = np.array([[K[0, 2]], [K[1, 2]]])
        out[f"kc_{side}"] = kc.reshape(5, 1)
        out[f"alpha_c_{side}"] = np.array([[K[0, 1] / K[0, 0]]])
    om, _ = cv2.Rodrigues(calib.R)
    out["om"] = om.reshape(3, 1)
    out["T"] = calib.T.reshape(3, 1)
    out["nx"] = np.array([[calib.image_size[0]]], dtype=np.float64)
    out["ny"] = np.array([[calib.image_size[1]]], dtype=np.float64)
    path = Path(path)
    with atomic_path(path) as tmp:
        scipy.io.savemat(str(tmp), out)

"""Kalibr camera chains (``camchain.yaml``, as ``kalibr_calibrate_cameras`` writes them) as the
values of a stereo calibration.

Read: ``cam0`` (left) and ``cam1`` (right), each with ``camera_model: pinhole``,
``intrinsics: [fu, fv, pu, pv]``, ``distortion_model`` ``radtan`` (``distortion_coeffs: [k1,
k2, r1, r2]``, OpenCV's ``k1 k2 p1 p2``), ``equidistant`` (``[k1, k2, k3, k4]``, OpenCV's
fisheye model) or ``none``, ``resolution: [width, height]``; ``cam1.T_cn_cnm1`` is the 4x4
transform from cam0's frame to cam1's (``X_cam1 = T X_cam0``, metres), i.e. throwcli's
``R = T[:3, :3]``, ``T = T[:3, 3]``. Further cameras (``cam2``...) are not used. Kalibr's
pixel convention (the centre of the first pixel at 0, 0) is OpenCV's, so ``K`` is taken as is.

Parsing needs PyYAML (``pip install 'throwcli[containers]'``); the values are checked
strictly here (one line naming ``camN.key``) and then by
:func:`throwcli.io.calibration.build_calibration` like every other format.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from throwcli.errors import InputError

#: Kalibr distortion_model -> (throwcli lens model, number of Kalibr coefficients)
KALIBR_MODELS = {"radtan": ("plumb_bob", 4), "equidistant": ("fisheye", 4), "none": ("plumb_bob", 0)}
_CAM0 = re.compile(r"^cam0\s*:\s*$", re.MULTILINE)


def is_camchain(path: Path) -> bool:
    """Whether ``path`` looks like a Kalibr camchain (a YAML file with a top-level ``cam0:``)."""
    path = Path(path)
    if path.suffix.lower() not in (".yaml", ".yml") or not path.is_file():
        return False
    try:
        head = path.read_text(errors="replace")[:100_000]
    except OSError:
        return False
    return not head.lstrip().startswith("%YAML") and _CAM0.search(head) is not None


def _numbers(path: Path, key: str, value, n: int | None) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(path, f"{key} must be a list of numbers, got {value!r}") from None
    if a.ndim != 1 or (n is not None and a.size != n):
        want = f"{n} numbers" if n is not None else "a list of numbers"
        raise InputError(path, f"{key} must be {want}, got {value!r}")
    if not np.all(np.isfinite(a)):
        raise InputError(path, f"{key} has a value that is not finite: {value!r}")
    return a


def _camera(path: Path, doc: dict, name: str) -> dict:
    cam = doc.get(name)
    if not isinstance(cam, dict):
        raise InputError(path, f"no {name} camera (a Kalibr camchain has cam0 and cam1)" if cam is None else f"{name} is not a mapping of keys")
    for key in ("camera_model", "intrinsics", "distortion_model", "distortion_coeffs", "resolution"):
        if key not in cam:
            raise InputError(path, f"{name}.{key} is missing")
    if cam["camera_model"] != "pinhole":
        raise InputError(path, f"{name}.camera_model {cam['camera_model']!r} is not read (pinhole only)")
    model = cam["distortion_model"]
    if model not in KALIBR_MODELS:
        raise InputError(path, f"{name}.distortion_model {model!r} is not read (known: {', '.join(KALIBR_MODELS)})")
    ours, n = KALIBR_MODELS[model]
    fu, fv, pu, pv = _numbers(path, f"{name}.intrinsics", cam["intrinsics"], 4)
    if not (fu > 0 and fv > 0):
        raise InputError(path, f"{name}.intrinsics has fu {fu!r}, fv {fv!r} (must be positive)")
    coeffs = cam["distortion_coeffs"]
    d = _numbers(path, f"{name}.distortion_coeffs", [] if coeffs is None else coeffs, None)
    if d.size != n:
        raise InputError(path, f"{name}.distortion_coeffs must be {n} numbers for {model}, got {d.size}")
    res = cam["resolution"]
    if not (isinstance(res, list) and len(res) == 2 and all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in res)):
        raise InputError(path, f"{name}.resolution must be [width, height] in whole pixels, got {res!r}")
    K = np.array([[fu, 0.0, pu], [0.0, fv, pv], [0.0, 0.0, 1.0]])
    D = np.zeros(5) if model == "none" else np.concatenate([d, [0.0]]) if ours == "plumb_bob" else d
    return {"K": K, "D": D, "model": ours, "kalibr_model": model, "size": (int(res[0]), int(res[1])), "raw": cam}


def read_camchain(path: Path) -> dict:
    """The calibration values of a Kalibr camchain, as keyword arguments of
    :func:`throwcli.io.calibration.build_calibration` (besides the path).

    Raises
    ------
    InputError
        Naming the file and ``camN.key``: a missing camera or key, a camera or distortion
        model that is not read, a wrong count of numbers, two cameras with different models
        or resolutions, a ``T_cn_cnm1`` that is not a rigid 4x4 transform.
    MissingExtra
        Without PyYAML.
    """
    from throwcli.io.containers.extra import MissingExtra

    try:
        import yaml
    except ImportError:
        raise MissingExtra("containers", "pyyaml") from None
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise InputError(path, f"cannot read the file ({exc.strerror or exc})") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else None
        raise InputError(path, f"not valid YAML ({getattr(exc, 'problem', None) or exc})", where) from None
    if not isinstance(doc, dict):
        raise InputError(path, "not a Kalibr camchain (no mapping with cam0, cam1)")
    c0, c1 = _camera(path, doc, "cam0"), _camera(path, doc, "cam1")
    if c0["kalibr_model"] != c1["kalibr_model"]:
        raise InputError(path, f"cam0.distortion_model {c0['kalibr_model']!r} and cam1.distortion_model {c1['kalibr_model']!r} differ "
                               "(throwcli takes one lens model for the pair)")
    if c0["size"] != c1["size"]:
        raise InputError(path, f"cam0.resolution {list(c0['size'])} and cam1.resolution {list(c1['size'])} differ")
    if "T_cn_cnm1" not in c1["raw"]:
        raise InputError(path, "cam1.T_cn_cnm1 is missing (the transform from cam0 to cam1)")
    rows = c1["raw"]["T_cn_cnm1"]
    try:
        M = np.asarray(rows, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(path, f"cam1.T_cn_cnm1 must be 4 rows of 4 numbers, got {rows!r}") from None
    if M.shape != (4, 4) or not np.all(np.isfinite(M)):
        raise InputError(path, f"cam1.T_cn_cnm1 must be 4 rows of 4 finite numbers, got shape {M.shape}")
    if not np.allclose(M[3], [0.0, 0.0, 0.0, 1.0]):
        raise InputError(path, f"cam1.T_cn_cnm1's last row must be [0, 0, 0, 1], got {M[3].tolist()}")
    names = {"K1": "cam0.intrinsics", "D1": "cam0.distortion_coeffs", "K2": "cam1.intrinsics", "D2": "cam1.distortion_coeffs",
             "R": "cam1.T_cn_cnm1 rotation", "T": "cam1.T_cn_cnm1 translation", "image_width": "cam0.resolution",
             "image_height": "cam0.resolution"}
    return {"size": c0["size"], "K1": c0["K"], "D1": c0["D"], "K2": c1["K"], "D2": c1["D"], "R": M[:3, :3].copy(),
            "T": M[:3, 3].copy(), "T_world_left": None, "names": names, "distortion_model": c0["model"], "units": "m"}

"""Stereo calibration files: OpenCV FileStorage (.yaml/.yml/.json/.xml) and Bouguet's
``Calib_Results_stereo.mat``; reading validates, writing is atomic."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from throwcli.camera import SUPPORTED_DIST_LENGTHS, Camera, StereoCalibration, rodrigues
from throwcli.errors import InputError
from throwcli.io.atomic import atomic_path

FILESTORAGE_SUFFIXES = {".yaml", ".yml", ".json", ".xml"}


def load_calibration(path: str | Path, world_from_left: np.ndarray | None = None) -> StereoCalibration:
    """Read and validate a stereo calibration.

    Parameters
    ----------
    path : path-like
        OpenCV FileStorage file or Bouguet ``.mat``.
    world_from_left : (4, 4) array, optional
        World transform to use when the file has none (Bouguet files never do); one in the
        file wins over nothing, this argument wins over the file.

    Raises
    ------
    InputError
        Missing file, unreadable content, or parameters that fail validation.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "calibration file not found")
    suffix = path.suffix.lower()
    if suffix == ".mat":
        calib = _load_bouguet(path)
    elif suffix in FILESTORAGE_SUFFIXES:
        calib = _load_filestorage(path)
    else:
        raise InputError(path, f"unsupported calibration format '{suffix}' (use .yaml, .yml, .json, .xml or .mat)")
    if world_from_left is not None:
        calib.T_world_left = _check_transform(path, "world_from_left", np.asarray(world_from_left, dtype=np.float64))
    calib.source = path
    return calib


def _read_fs_mat(fs, path: Path, key: str, required: bool = True):
    node = fs.getNode(key)
    if node.empty():
        if required:
            raise InputError(path, f"missing '{key}'")
        return None
    m = node.mat()
    if m is None:
        if node.isReal() or node.isInt():
            return np.array([node.real()], dtype=np.float64)
        if node.isSeq():
            vals = [node.at(i).real() for i in range(node.size())]
            return np.array(vals, dtype=np.float64)
        raise InputError(path, f"'{key}' is not a matrix")
    return np.asarray(m, dtype=np.float64)


def _load_filestorage(path: Path) -> StereoCalibration:
    import cv2

    if path.stat().st_size == 0:
        raise InputError(path, "calibration file is empty")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # cv2 5.x wraps parse errors in SystemError
        cause = exc.__cause__ or exc
        msg = str(cause).strip().splitlines()[-1] if str(cause).strip() else "parse error"
        raise InputError(path, f"not a readable OpenCV FileStorage file ({msg[:120]})") from None
    if not fs.isOpened():
        raise InputError(path, "not a readable OpenCV FileStorage file")
    try:
        w = fs.getNode("image_width")
        h = fs.getNode("image_height")
        if w.empty() or h.empty():
            raise InputError(path, "missing 'image_width' or 'image_height'")
        size = (int(w.real()), int(h.real()))
        K1 = _read_fs_mat(fs, path, "K1")
        D1 = _read_fs_mat(fs, path, "D1")
        K2 = _read_fs_mat(fs, path, "K2")
        D2 = _read_fs_mat(fs, path, "D2")
        R = _read_fs_mat(fs, path, "R")
        T = _read_fs_mat(fs, path, "T")
        Tw = _read_fs_mat(fs, path, "T_world_left", required=False)
    finally:
        fs.release()
    return build_calibration(path, size, K1, D1, K2, D2, R, T, Tw)


def _load_bouguet(path: Path) -> StereoCalibration:
    import scipy.io

    try:
        m = scipy.io.loadmat(str(path))
    except Exception as exc:  # scipy raises several types for corrupt files
        raise InputError(path, f"not a readable MATLAB .mat file ({type(exc).__name__})") from None

    def get(key: str) -> np.ndarray:
        if key not in m:
            raise InputError(path, f"missing '{key}'")
        return np.asarray(m[key], dtype=np.float64).ravel()

    cams = []
    for side in ("left", "right"):
        fc = get(f"fc_{side}")
        cc = get(f"cc_{side}")
        kc = get(f"kc_{side}")
        alpha = get(f"alpha_c_{side}") if f"alpha_c_{side}" in m else np.zeros(1)
        if fc.size != 2 or cc.size != 2 or alpha.size != 1:
            raise InputError(path, f"fc_{side}/cc_{side}/alpha_c_{side} have wrong sizes")
        K = np.array([[fc[0], fc[0] * alpha[0], cc[0]], [0.0, fc[1], cc[1]], [0.0, 0.0, 1.0]])
        cams.append((K, kc))
    om = get("om")
    T = get("T")
    if om.size != 3:
        raise InputError(path, "'om' must have 3 elements")
    _check_finite(path, "om", om)
    R = rodrigues(om)
    size = (int(get("nx")[0]), int(get("ny")[0]))
    return build_calibration(path, size, cams[0][0], cams[0][1], cams[1][0], cams[1][1], R, T, None)


def _check_finite(path: Path, key: str, a: np.ndarray) -> None:
    if not np.all(np.isfinite(a)):
        raise InputError(path, f"'{key}' contains NaN or inf")


def _check_K(path: Path, key: str, K: np.ndarray) -> np.ndarray:
    if K.size != 9:
        raise InputError(path, f"'{key}' must be 3x3, got {K.size} elements")
    K = K.reshape(3, 3)
    _check_finite(path, key, K)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(path, f"'{key}' has a non-positive focal length (fx={K[0, 0]:g}, fy={K[1, 1]:g})")
    if not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0 or abs(np.linalg.det(K)) < 1e-12:
        raise InputError(path, f"'{key}' is singular or not an upper-triangular camera matrix")
    return K


def _check_D(path: Path, key: str, D: np.ndarray) -> np.ndarray:
    D = D.ravel()
    if D.size not in SUPPORTED_DIST_LENGTHS:
        raise InputError(path, f"'{key}' has {D.size} coefficients; supported: 4, 5, 8, 12 or 14")
    _check_finite(path, key, D)
    return D


def _check_rotation(path: Path, key: str, R: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    if R.size != 9:
        raise InputError(path, f"'{key}' must be 3x3, got {R.size} elements")
    R = R.reshape(3, 3)
    _check_finite(path, key, R)
    if not np.allclose(R @ R.T, np.eye(3), atol=tol) or abs(np.linalg.det(R) - 1.0) > tol:
        raise InputError(path, f"'{key}' is not a rotation (R R^T != I or det != 1)")
    return R


def _check_transform(path: Path, key: str, M: np.ndarray) -> np.ndarray:
    if M.size != 16:
        raise InputError(path, f"'{key}' must be 4x4, got {M.size} elements")
    M = M.reshape(4, 4)
    _check_finite(path, key, M)
    if not np.allclose(M[3], [0, 0, 0, 1]):
        raise InputError(path, f"'{key}' last row must be [0, 0, 0, 1]")
    _check_rotation(path, f"{key} rotation part", M[:3, :3])
    return M


def build_calibration(path, size, K1, D1, K2, D2, R, T, T_world_left) -> StereoCalibration:
    """Validate raw arrays and assemble a :class:`StereoCalibration` (InputError on failure)."""
    path = Path(path) if path is not None else None
    if size[0] <= 0 or size[1] <= 0:
        raise InputError(path, f"image size {size[0]}x{size[1]} is not positive")
    K1 = _check_K(path, "K1", np.asarray(K1, dtype=np.float64))
    K2 = _check_K(path, "K2", np.asarray(K2, dtype=np.float64))
    D1 = _check_D(path, "D1", np.asarray(D1, dtype=np.float64))
    D2 = _check_D(path, "D2", np.asarray(D2, dtype=np.float64))
    R = _check_rotation(path, "R", np.asarray(R, dtype=np.float64))
    T = np.asarray(T, dtype=np.float64).ravel()
    if T.size != 3:
        raise InputError(path, f"'T' must have 3 elements, got {T.size}")
    _check_finite(path, "T", T)
    if np.linalg.norm(T) == 0:
        raise InputError(path, "'T' is zero: the cameras have no baseline")
    Tw = None if T_world_left is None else _check_transform(path, "T_world_left", np.asarray(T_world_left, dtype=np.float64))
    return StereoCalibration(
        image_size=(int(size[0]), int(size[1])),
        left=Camera(K1, D1),
        right=Camera(K2, D2),
        R=R,
        T=T,
        T_world_left=Tw,
        source=path,
    )


def save_calibration(path: str | Path, calib: StereoCalibration) -> None:
    """Write a calibration as OpenCV FileStorage (format from the suffix), atomically."""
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
        fs.release()


def _fs_format(suffix: str) -> int:
    import cv2

    return {
        ".json": cv2.FILE_STORAGE_FORMAT_JSON,
        ".xml": cv2.FILE_STORAGE_FORMAT_XML,
    }.get(suffix.lower(), cv2.FILE_STORAGE_FORMAT_YAML)


def save_bouguet_mat(path: str | Path, calib: StereoCalibration) -> None:
    """Write a calibration in Bouguet's ``Calib_Results_stereo.mat`` layout (5-coefficient kc)."""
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

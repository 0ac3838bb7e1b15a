"""The hybrid predictor's fleet constants, measured once per database and rate.

:func:`~throwcli.predict.hybrid.fit_fleet` measures drag, the bounce map, the blend and the
conformal scale on the references by leave-one-out: seconds of work that depend only on the
database, the grid's rate and the code. Every ``predict`` call and every flight of a
``batch`` would repeat it, so the result is kept in memory for the process and on disk (the
user cache directory, :func:`throwcli.backends.cache_dir`, ``fleet/``), keyed by a digest of
the database's arrays, the rate, the contact height and the source of the modules that
compute it. A cache hit gives exactly the constants a fit gives (floats are stored with
``repr``, which round-trips), so outputs are the same bytes either way.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import fields
from pathlib import Path

import numpy as np

from throwcli import backends
from throwcli.io.atomic import write_json
from throwcli.io.database import ReferenceDB
from throwcli.predict import catchzone, hybrid, kernels, physics, predictor
from throwcli.stages import knn
from throwcli.predict.hybrid import FleetConstants, fit_fleet

_MEMO: dict[str, FleetConstants] = {}
#: bump when the stored layout changes
_LAYOUT = 1


def _code_digest() -> str:
    """A digest of the source that decides the constants (the fit, the model, the k-NN whose
    leave-one-out predictions calibrate the blend and the scale, the tunables)."""
    from throwcli import config

    h = hashlib.sha256()
    for mod in (hybrid, catchzone, physics, kernels, predictor, knn, config):
        h.update(Path(mod.__file__).read_bytes())
    return h.hexdigest()


def fleet_key(db: ReferenceDB, fps: float) -> str:
    """The cache key of ``db``'s constants on a ``fps`` grid."""
    h = hashlib.sha256()
    h.update(f"{_LAYOUT}|{float(fps)!r}|{db.contact_z()!r}|{_code_digest()}".encode())
    h.update(np.ascontiguousarray(db.lengths, dtype=np.int64).tobytes())
    for i in range(db.n_trajectories):
        h.update(np.ascontiguousarray(db.trajectory(i), dtype=np.float64).tobytes())
    return h.hexdigest()


def _to_json(c: FleetConstants) -> dict:
    out = {}
    for f in fields(c):
        v = getattr(c, f.name)
        if isinstance(v, np.ndarray):
            out[f.name] = {"array": v.tolist(), "shape": list(v.shape)}
        elif isinstance(v, tuple):
            out[f.name] = {"tuple": [float(x) for x in v]}
        elif v is None:
            out[f.name] = None
        else:
            out[f.name] = v.item() if hasattr(v, "item") else v
    return out


def _from_json(d: dict) -> FleetConstants:
    kw = {}
    for f in fields(FleetConstants):
        v = d[f.name]
        if isinstance(v, dict) and "array" in v:
            kw[f.name] = np.asarray(v["array"], dtype=np.float64).reshape(v["shape"])
        elif isinstance(v, dict) and "tuple" in v:
            kw[f.name] = tuple(float(x) for x in v["tuple"])
        else:
            kw[f.name] = v
    return FleetConstants(**kw)


def fleet_constants(db: ReferenceDB, fps: float, use_disk: bool = True) -> FleetConstants:
    """The hybrid predictor's constants for ``db`` on a ``fps`` grid: from memory, the disk
    cache, or measured by :func:`~throwcli.predict.hybrid.fit_fleet` (and stored).

    Parameters
    ----------
    db : ReferenceDB
        The reference database.
    fps : float
        The prediction grid's rate (the flight's).
    use_disk : bool
        Read and write the on-disk cache (an unwritable cache directory is skipped silently:
        the cache only saves time).

    Returns
    -------
    FleetConstants
        A fresh copy: callers may change it.
    """
    key = fleet_key(db, fps)
    hit = _MEMO.get(key)
    path = backends.cache_dir() / "fleet" / f"{key}.json"
    if hit is None and use_disk:
        try:
            hit = _from_json(json.loads(path.read_text()))
        except (OSError, ValueError, KeyError, TypeError):
            hit = None
    if hit is None:
        times = [np.arange(int(L)) / fps for L in db.lengths]
        hit = fit_fleet(times, [db.trajectory(i) for i in range(db.n_trajectories)], fps, db.contact_z())
        if use_disk:
            try:
                write_json({"key": key, **_to_json(hit)}, path)
            except Exception:  # noqa: BLE001 - a read-only home or a full disk costs only time
                pass
    _MEMO[key] = hit
    return _from_json(_to_json(hit))


def same_constants(a: FleetConstants, b: FleetConstants) -> bool:
    """Field-by-field equality (NaN equal to NaN), for tests."""
    for f in fields(FleetConstants):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True):
                return False
        elif isinstance(x, tuple):
            if len(x) != len(y) or any(not (p == q or (math.isnan(p) and math.isnan(q))) for p, q in zip(x, y)):
                return False
        elif x != y and not (isinstance(x, float) and math.isnan(x) and math.isnan(y)):
            return False
    return True

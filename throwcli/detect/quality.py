"""Quality per frame (beyond the thesis): the evidence behind each position, so that a user can
trust or filter a row of ``tracks.csv``, and the rule that keeps weak evidence from being ``ok``.

Per camera: the **edge support** of the circle (fraction of its circumference confirmed by
edge pixels, :func:`throwcli.stages.support.edge_support`), the **reprojection residual**
(px from the measured centre to the triangulated ball projected back through that camera
with :func:`throwcli.camera.project_point`, the outline's centre where the sphere bias is
corrected) and the **radius ratio** (measured radius over ``f R / Z``, the radius a ball of
the known size shows at the triangulated depth); per frame the stereo check's **verdict**
and which **background** the frame was detected with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from throwcli import config
from throwcli.stages.stereo import quality_geometry
from throwcli.stages.support import edge_support

#: The quality columns of tracks.csv, after the contract's (in this order).
QUALITY_COLUMNS = [
    "left_support", "right_support", "left_residual_px", "right_residual_px",
    "left_radius_ratio", "right_radius_ratio", "stereo_verdict", "background",
]

#: Verdict words of the ``stereo_verdict`` column (empty: no pair was triangulated).
VERDICT_WORDS = ("consistent", "off_track", "inconsistent")

#: Which background a frame was detected with (the ``background`` column).
BACKGROUND_SOURCES = ("recorded", "estimated", "none")


@dataclass(frozen=True)
class FrameQuality:
    """The evidence behind one frame's position (NaN where unknown).

    Attributes
    ----------
    support : (left, right)
        Edge support of each circle, 0 to 1.
    residual_px : (left, right)
        Reprojection residual per camera, px.
    radius_ratio : (left, right)
        Measured radius over the radius expected at the triangulated depth.
    expected_r : (left, right)
        That expected radius ``f R / Z``, px.
    """

    support: tuple[float, float] = (math.nan, math.nan)
    residual_px: tuple[float, float] = (math.nan, math.nan)
    radius_ratio: tuple[float, float] = (math.nan, math.nan)
    expected_r: tuple[float, float] = (math.nan, math.nan)

    def weak(self) -> str | None:
        """Why the evidence is too weak for ``ok`` (None when it is not).

        Both circles' edge support must reach :data:`~throwcli.config.QUALITY_MIN_SUPPORT`,
        and both radii must lie within :data:`~throwcli.config.QUALITY_RADIUS_TOL` times
        ``f R / Z`` plus :data:`~throwcli.config.QUALITY_RADIUS_PAD_PX` of it: a circle
        fitted partly to something else has the wrong size as well as the wrong centre, and
        its centre error along the epipolar line leaves no stereo residual. (The stereo
        check's own radius test is looser; it picks the pair, this one judges it.)
        """
        s = min(self.support)
        if not s >= config.QUALITY_MIN_SUPPORT:
            return f"edge support {s:.2f} < {config.QUALITY_MIN_SUPPORT:g}"
        for side, q, r in zip(("left", "right"), self.radius_ratio, self.expected_r):
            if not abs(q - 1.0) * r <= config.QUALITY_RADIUS_TOL * r + config.QUALITY_RADIUS_PAD_PX:
                return f"{side} radius {q * r:.1f} px where the depth says {r:.1f} px"
        return None


def support_pair(edges, fits, tol: float = config.QUALITY_SUPPORT_TOL_PX) -> tuple[float, float]:
    """Edge support of the left and right circle on their edge maps (subimage px)."""
    return tuple(edge_support(e, f.x, f.y, f.r, tol) if f.ok else math.nan for e, f in zip(edges, fits))


def geometry(calib, X_left: np.ndarray, uv, radii, ball_radius: float, sphere_bias: bool):
    """Per-camera reprojection residual (px) and radius ratio of a triangulated ball.

    Parameters
    ----------
    calib : StereoCalibration
    X_left : (3,)
        The triangulated centre, left camera frame.
    uv : ((u, v), (u, v))
        The measured full-frame centres (left, right).
    radii : (r_left, r_right)
        The measured radii, px.
    ball_radius : float
    sphere_bias : bool
        Compare with the centre of the sphere's projected outline (what a circle fit
        measures, and what the corrected triangulation assumed) rather than the projected
        centre.

    Returns
    -------
    ((res_left, res_right), (ratio_left, ratio_right), (expected_left, expected_right))
        Residuals px, radius ratios, expected radii px (NaN behind a camera).
    """
    out = np.empty(6)
    L, Rc = calib.left, calib.right
    Xr = calib.left_to_right(X_left)[0]
    quality_geometry(float(X_left[0]), float(X_left[1]), float(X_left[2]), float(Xr[0]), float(Xr[1]), float(Xr[2]),
                     float(uv[0][0]), float(uv[0][1]), float(uv[1][0]), float(uv[1][1]), float(radii[0]),
                     float(radii[1]), L.K, L.dist14, L.tilt, Rc.K, Rc.dist14, Rc.tilt, float(ball_radius),
                     bool(sphere_bias), out)
    return ((float(out[0]), float(out[1])), (float(out[2]), float(out[3])), (float(out[4]), float(out[5])))

"""Placido videokeratoscope device model: camera intrinsics plus the illuminated ring target.

Frame (the architecture's convention, specialised to topography)
-----------------------------------------------------------------
* The corneal apex is at the origin; the apex plane is ``z = 0``.
* **z** points along the optical axis *into the eye* (the direction light travels from the
  Placido target to the cornea). The eye looks toward ``-z``; the camera and the Placido
  target therefore sit at **negative z**.
* **x** is to the examiner's right and **y** up, both *as seen in the image*.
* Image pixels: ``x_px`` is the column, ``y_px`` the row (rows go *down*), pixel centres at
  integer coordinates (OpenCV convention). So ``x_mm ∝ +(x_px - cx_px)`` and
  ``y_mm ∝ -(y_px - cy_px)``.
* Azimuths (``azimuth_rad``) are counterclockwise from +x as seen in the image (TABO-like).

The camera is a pinhole (no distortion) whose centre of projection (entrance pupil) lies on
the optical axis at ``z = camera.z_mm = -working_distance_mm`` and which looks along +z
through the central hole of the Placido cone.

The Placido target is a surface of revolution about the optical axis: a polyline *profile*
of ``(radius_mm, z_mm)`` points from its inner (camera) end to its outer (eye) end; each
profile segment is a cone frustum. Ring **edges** (the boundaries between bright and dark
bands, the features a detector localises) are circles on that surface, listed from the
innermost outward, each with a polarity: ``+1`` = dark -> bright going outward (away from
the axis along the profile, which is also outward in the image), ``-1`` = bright -> dark.
Polarities alternate. Everything before the first edge (the camera hole side) and after the
last edge has the brightness implied by the neighbouring edge's polarity.

The target may be tilted about the camera's centre of projection (``Placido.axis_tilt``:
the slopes of its axis, x and y): the device frame of one exam is the *keratoscopic* frame
(z through the camera centre and the corneal reflex, where clinical maps are centred), in
which a Placido cone mounted on the camera's axis appears tilted when the eye is decentred
in the cone. :func:`target_pose` gives the rotation.

What varies between exams of one device (a hand-held phone attachment) is data too: the
``[exam]`` table states the prior spreads of the eye's axial position
(``eye_distance_sd_mm``, searched within ``eye_distance_range_mm``), of the camera's
position against the target (``camera_offset_sd_mm``) and of the focal length when nothing
of known size is in the frame (``focal_sd``); the ``[aperture]`` table the target's front
opening, which the camera sees directly around the eye (its radius and axial position: the
exam's magnification, :mod:`vrr_clinic.topography.reconstruct.exam`) and, optionally, its
calibrated out-of-roundness as the camera sees it (``out_of_round_*``: a 2nd harmonic, used
to fit a rim the frame cuts, :mod:`vrr_clinic.topography.rings.aperture`).
``Device.for_exam(...)`` is the device of one exam.

Stable API (used by the reconstruction stage — keep these signatures):

* :class:`Device`, :class:`Camera`, :class:`Placido` (frozen dataclasses)
* :func:`load_device` ``(name_or_path) -> Device``
* :func:`pixel_to_ray` ``(device, x_px, y_px) -> (origin (3,N) mm, direction (3,N) unit)``
* :func:`project_points` ``(device, points_mm (3,N)) -> (x_px (N,), y_px (N,))``
* :func:`edge_point_3d` ``(device, ring_index, azimuth_rad) -> (3,N) mm``
* ``Device.edge_radius_mm``, ``Device.edge_z_mm``, ``Device.edge_polarity`` (arrays),
  ``Device.n_edges``, ``Device.scaled(width_px)`` (same optics on a resized image).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UserError
from .uncertainty.repeatability_table import Repeatability  # the [repeatability] table

__all__ = [
    "Camera",
    "Placido",
    "Device",
    "load_device",
    "device_names",
    "pixel_to_ray",
    "project_points",
    "edge_point_3d",
    "target_pose",
    "to_target_frame",
    "from_target_frame",
    "DARK_TO_BRIGHT",
    "BRIGHT_TO_DARK",
]

DARK_TO_BRIGHT = 1
BRIGHT_TO_DARK = -1
_POLARITY_NAMES = {"dark_to_bright": DARK_TO_BRIGHT, "bright_to_dark": BRIGHT_TO_DARK}


@dataclass(frozen=True)
class Camera:
    """Pinhole camera on the optical axis looking along +z.

    ``focal_x_px``/``focal_y_px``: focal length in pixels; ``cx_px``/``cy_px``: principal
    point (pixel coordinates, centres at integers); ``z_mm``: centre of projection on the
    axis (negative: in front of the eye).
    """

    width_px: int
    height_px: int
    focal_x_px: float
    focal_y_px: float
    cx_px: float
    cy_px: float
    z_mm: float

    @property
    def focal_px(self) -> float:
        """Mean focal length in pixels."""
        return 0.5 * (self.focal_x_px + self.focal_y_px)


@dataclass(frozen=True)
class Placido:
    """The ring target: a surface of revolution with ring edges on it.

    ``profile_r_mm``/``profile_z_mm``: the generating polyline from the inner end to the
    outer end. ``edge_r_mm``/``edge_z_mm``: edge circles (on the profile), inner -> outer.
    ``edge_polarity``: +1 dark->bright outward, -1 bright->dark. ``dark_level`` and
    ``bright_level``: relative radiance of the bands (bright = 1 by convention).
    ``edge_s_mm``: arc length of each edge along the profile (computed).
    """

    profile_r_mm: tuple[float, ...]
    profile_z_mm: tuple[float, ...]
    edge_r_mm: tuple[float, ...]
    edge_z_mm: tuple[float, ...]
    edge_polarity: tuple[int, ...]
    dark_level: float = 0.04
    bright_level: float = 1.0
    edge_s_mm: tuple[float, ...] = field(default=())
    #: the target's axis in the device frame, as slopes (dx/dz, dy/dz); the target is
    #: rotated about the camera's centre of projection (see :func:`target_pose`)
    axis_tilt: tuple[float, float] = (0.0, 0.0)

    def profile_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(r, z, cumulative arc length s) of the profile vertices, float64."""
        r = np.asarray(self.profile_r_mm, dtype=np.float64)
        z = np.asarray(self.profile_z_mm, dtype=np.float64)
        s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(r), np.diff(z)))])
        return r, z, s


@dataclass(frozen=True)
class Device:
    """A Placido topographer: camera + ring target + nominal working distance.

    ``working_distance_mm``: corneal apex to the camera's centre of projection along the
    axis (so ``camera.z_mm == -working_distance_mm``). ``reference_radius_mm`` is the
    sphere used to design/describe the device (edge coverage on that sphere).
    ``positioning_sd_mm``: 1-sigma axial positioning error of an exam (the corneal vertex
    relative to the working plane); ``calibration_scale_sd``: 1-sigma relative
    magnification error left after calibration. Both are the priors of the uncertainty
    stage, and ``vrr topo synth`` places each synthetic exam within ``positioning_sd_mm``.
    ``repeatability``: the exam-to-exam perturbations of the file's ``[repeatability]``
    table (:class:`Repeatability`; None =
    none stated).
    """

    name: str
    description: str
    camera: Camera
    placido: Placido
    working_distance_mm: float
    reference_radius_mm: float = 7.8
    source: str = ""
    positioning_sd_mm: float = 0.003
    calibration_scale_sd: float = 5e-5
    repeatability: Any = None
    #: the target's front opening seen directly by the camera: radius and z (mm), or None
    aperture_radius_mm: float | None = None
    aperture_z_mm: float | None = None
    #: the opening's out-of-roundness as the camera sees it, a calibrated 2nd harmonic of
    #: its image radius, r(phi) = R (1 + rel cos 2(phi - axis)): amplitude (fraction of the
    #: radius) and axis (deg of the longest radius, counter-clockwise from the image's +x,
    #: y up, in the frame as captured: width_px x height_px), each with its 1 sigma; rel 0 =
    #: round (a partial rim is then fitted as a circle and its sigma widened instead)
    aperture_out_of_round_rel: float = 0.0
    aperture_out_of_round_axis_deg: float = 0.0
    aperture_out_of_round_rel_sd: float = 0.0
    aperture_out_of_round_axis_sd_deg: float = 0.0
    #: what the reconstruction uses: the ring ``edges`` or the ``band_centres`` between them,
    #: from feature ``first_feature`` outward (the innermost may be unusable: next to the
    #: camera hole's reflex it is the most biased by blur)
    features: str = "edges"
    first_feature: int = 0
    #: exam-to-exam spreads (priors): the eye's axial position (SD, and the range searched
    #: around the nominal), the camera's axial position against the target, the focal length
    #: (relative) when the frame holds nothing of known size
    eye_distance_sd_mm: float = 0.0
    eye_distance_range_mm: float = 0.0
    camera_offset_sd_mm: float = 0.0
    focal_sd: float = 0.0
    #: the innermost rings (features) the eye-distance fit uses (0 = all)
    distance_rings: int = 0
    #: the principal point is the corneal reflex (an exam in the keratoscopic frame): the
    #: cornea's normal on the axis points at the camera, which the reconstruction imposes
    reflex_at_principal: bool = False

    # --- convenient arrays -------------------------------------------------------------
    @property
    def n_edges(self) -> int:
        """Number of Placido ring edges."""
        return len(self.placido.edge_r_mm)

    @property
    def edge_radius_mm(self) -> np.ndarray:
        """Placido edge radii (mm), float64 array (n_edges,)."""
        return np.asarray(self.placido.edge_r_mm, dtype=np.float64)

    @property
    def edge_z_mm(self) -> np.ndarray:
        """Placido edge axial positions z (mm), float64 array (n_edges,)."""
        return np.asarray(self.placido.edge_z_mm, dtype=np.float64)

    @property
    def edge_polarity(self) -> np.ndarray:
        """Placido edge polarities (+1 dark->bright outward, -1 bright->dark), int64 (n_edges,)."""
        return np.asarray(self.placido.edge_polarity, dtype=np.int64)

    @property
    def edge_s_mm(self) -> np.ndarray:
        """Arc length of each edge along the Placido profile (mm), float64 (n_edges,)."""
        return np.asarray(self.placido.edge_s_mm, dtype=np.float64)

    @property
    def cone_front_distance_mm(self) -> float:
        """Distance from the apex plane to the nearest point of the target (its outer end)."""
        return float(-max(self.placido.profile_z_mm))

    def for_exam(self, *, focal_px: float | None = None,
                 principal_px: tuple[float, float] | None = None,
                 axis_tilt: tuple[float, float] | None = None, eye_shift_mm: float = 0.0,
                 camera_shift_mm: float = 0.0, positioning_sd_mm: float | None = None,
                 calibration_scale_sd: float | None = None,
                 reflex_at_principal: bool | None = None) -> Device:
        """The device of one exam: ``focal_px`` (both axes; the pixel aspect is kept),
        ``principal_px`` (the keratoscopic axis in the image), the target's ``axis_tilt``,
        the eye ``eye_shift_mm`` further from the device than nominal (camera and target
        move together by -eye_shift along z), the camera ``camera_shift_mm`` further back
        from the target, the remaining (posterior) spreads of the axial position and of
        the magnification, which the uncertainty stage takes as its priors, and whether the
        principal point is the corneal reflex (``reflex_at_principal``)."""
        cam = self.camera
        fx, fy = cam.focal_x_px, cam.focal_y_px
        if focal_px is not None:
            fy, fx = focal_px * fy / fx, float(focal_px)
        cx, cy = (cam.cx_px, cam.cy_px) if principal_px is None else principal_px
        dz = -float(eye_shift_mm)
        new_cam = replace(cam, focal_x_px=fx, focal_y_px=fy, cx_px=float(cx), cy_px=float(cy),
                          z_mm=cam.z_mm + dz - float(camera_shift_mm))
        pl = self.placido
        new_pl = replace(
            pl, profile_z_mm=tuple(z + dz for z in pl.profile_z_mm),
            edge_z_mm=tuple(z + dz for z in pl.edge_z_mm),
            axis_tilt=pl.axis_tilt if axis_tilt is None else (float(axis_tilt[0]),
                                                              float(axis_tilt[1])))
        return replace(
            self, camera=new_cam, placido=new_pl,
            working_distance_mm=self.working_distance_mm - dz + float(camera_shift_mm),
            aperture_z_mm=None if self.aperture_z_mm is None else self.aperture_z_mm + dz,
            positioning_sd_mm=(self.positioning_sd_mm if positioning_sd_mm is None
                               else float(positioning_sd_mm)),
            calibration_scale_sd=(self.calibration_scale_sd if calibration_scale_sd is None
                                  else float(calibration_scale_sd)),
            reflex_at_principal=(self.reflex_at_principal if reflex_at_principal is None
                                 else bool(reflex_at_principal)))

    def feature_device(self) -> Device:
        """The device whose "edges" are the features the reconstruction fits: itself for
        ``features = "edges"``; for ``"band_centres"`` one circle on the target profile per
        band (between consecutive edges), placed where a cornea images it half-way between
        the images of the band's two edges (solved on the device's reference sphere at this
        device's camera position; for other corneas the difference is of second order) --
        the band's centre, which its two edges bracket symmetrically whatever the band's
        apparent width. (The arc-length mid-point alone would be imaged up to 0.09 px off
        the edges' mean on the SmartKC cone, which biases the eye-distance fit by 0.1 mm.)"""
        if self.features == "edges":
            return self
        from .mirror import conic_circle_image_radii

        pr, pz, ps = self.placido.profile_arrays()
        s = self.edge_s_mm
        cam = self.camera
        R = self.reference_radius_mm

        def img(arc):
            return conic_circle_image_radii(R, 0.0, cam.z_mm, cam.focal_x_px,
                                            np.interp(arc, ps, pr), np.interp(arc, ps, pz))

        e = img(s)
        target = 0.5 * (e[:-1] + e[1:])
        lo, hi = s[:-1].copy(), s[1:].copy()
        ok = np.isfinite(target)
        for _ in range(40):  # the image radius grows with arc length along the profile
            mid = 0.5 * (lo + hi)
            below = img(mid) < target
            lo = np.where(below, mid, lo)
            hi = np.where(below, hi, mid)
        sm = np.where(ok, 0.5 * (lo + hi), 0.5 * (s[:-1] + s[1:]))
        r = np.interp(sm, ps, pr)
        z = np.interp(sm, ps, pz)
        pol = tuple(int(v) for v in self.edge_polarity[:-1])  # the band's inner edge
        pl = replace(self.placido, edge_r_mm=tuple(float(v) for v in r),
                     edge_z_mm=tuple(float(v) for v in z), edge_polarity=pol,
                     edge_s_mm=tuple(float(v) for v in sm))
        return replace(self, placido=pl, features="edges",
                       description=f"{self.description} (band centres)")

    def scaled(self, width_px: int, height_px: int | None = None) -> Device:
        """The same optics imaged onto a resized sensor (focal length and principal point
        scale with the image width; the aspect ratio is kept unless ``height_px`` is given).
        """
        width_px = int(width_px)
        if width_px < 16:
            raise UserError(f"image size must be at least 16 px, got {width_px}")
        k = width_px / self.camera.width_px
        if height_px is None:
            height_px = max(16, int(round(self.camera.height_px * k)))
        ky = height_px / self.camera.height_px
        cam = self.camera
        new = replace(
            cam,
            width_px=width_px,
            height_px=int(height_px),
            focal_x_px=cam.focal_x_px * k,
            focal_y_px=cam.focal_y_px * ky,
            cx_px=(cam.cx_px + 0.5) * k - 0.5,
            cy_px=(cam.cy_px + 0.5) * ky - 0.5,
        )
        return replace(self, camera=new)

    def fitted_to(self, width_px: int, height_px: int) -> Device:
        """The nominal optics for an image of ``width_px`` x ``height_px`` whose content may
        be rotated or cropped: one uniform scale (pixels stay square -- a frame turned by 90
        deg must not stretch the optics), by the width when the aspect ratio matches the
        device's, else by the longer side; the principal point at the image centre."""
        cam = self.camera
        w, h = int(width_px), int(height_px)
        if w < 16 or h < 16:
            raise UserError(f"image size must be at least 16 px, got {w} x {h}")
        if abs(w * cam.height_px - h * cam.width_px) <= max(w, h):  # same aspect ratio
            return self.scaled(w, h)
        k = max(w, h) / max(cam.width_px, cam.height_px)
        new = replace(cam, width_px=w, height_px=h, focal_x_px=cam.focal_x_px * k,
                      focal_y_px=cam.focal_y_px * k, cx_px=(w - 1) / 2.0,
                      cy_px=(h - 1) / 2.0)
        return replace(self, camera=new)


# --------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------

def pixel_to_ray(device: Device, x_px, y_px) -> tuple[np.ndarray, np.ndarray]:
    """Camera rays through pixel coordinates.

    ``x_px`` (column) and ``y_px`` (row) are arrays of any matching shape (flattened, N
    values). Returns ``origin`` (3, N) — the camera centre ``(0, 0, camera.z_mm)`` — and
    ``direction`` (3, N), unit vectors with positive z (toward the eye).
    """
    cam = device.camera
    x = np.asarray(x_px, dtype=np.float64).ravel()
    y = np.asarray(y_px, dtype=np.float64).ravel()
    if x.shape != y.shape:
        raise ValueError("x_px and y_px must have the same number of elements")
    d = np.empty((3, x.size))
    d[0] = (x - cam.cx_px) / cam.focal_x_px
    d[1] = -(y - cam.cy_px) / cam.focal_y_px
    d[2] = 1.0
    d /= np.sqrt((d * d).sum(axis=0))
    o = np.zeros((3, x.size))
    o[2] = cam.z_mm
    return o, d


def project_points(device: Device, points_mm) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection of world points (3, N) in mm to pixel coordinates (x_px, y_px).

    Points must lie in front of the camera (z > camera.z_mm); others give NaN.
    """
    cam = device.camera
    p = np.asarray(points_mm, dtype=np.float64).reshape(3, -1)
    dz = p[2] - cam.z_mm
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(dz > 0, cam.cx_px + cam.focal_x_px * p[0] / dz, np.nan)
        v = np.where(dz > 0, cam.cy_px - cam.focal_y_px * p[1] / dz, np.nan)
    return u, v


def target_pose(device: Device) -> tuple[np.ndarray, np.ndarray] | None:
    """The target's pose in the device frame: ``(M, C)`` with ``M`` the rotation (3, 3) that
    takes target-frame directions to the device frame (the target's axis ``M e_z`` has the
    slopes ``Placido.axis_tilt``) and ``C`` (3,) the camera centre it rotates about; a
    point ``q`` of the target frame is ``C + M (q - C)`` in the device frame. None when the
    target is coaxial (no tilt)."""
    tx, ty = device.placido.axis_tilt
    if tx == 0.0 and ty == 0.0:
        return None
    a = np.array([tx, ty, 1.0])
    a /= np.linalg.norm(a)
    # the smallest rotation taking e_z to a (Rodrigues)
    v = np.array([-a[1], a[0], 0.0])  # e_z x a
    c = a[2]
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    M = np.eye(3) + vx + vx @ vx / (1.0 + c)
    return M, np.array([0.0, 0.0, device.camera.z_mm])


def to_target_frame(pose, points, directions=None):
    """Points (3, N) (and directions) from the device frame to the target frame of ``pose``
    (:func:`target_pose`; None = the same frame)."""
    if pose is None:
        return points if directions is None else (points, directions)
    M, C = pose
    p = C[:, None] + M.T @ (points - C[:, None])
    if directions is None:
        return p
    return p, M.T @ directions


def from_target_frame(pose, points):
    """Points (3, N) from the target frame of ``pose`` to the device frame."""
    if pose is None:
        return points
    M, C = pose
    return C[:, None] + M @ (points - C[:, None])


def edge_point_3d(device: Device, ring_index, azimuth_rad) -> np.ndarray:
    """World points (3, N) on ring edge circle(s) at the given azimuth(s).

    ``ring_index`` (int or int array, 0 = innermost edge) and ``azimuth_rad`` (float or
    array, counterclockwise from +x as seen in the image, about the target's own axis)
    broadcast against each other.
    """
    k = np.asarray(ring_index)
    a = np.asarray(azimuth_rad, dtype=np.float64)
    k, a = np.broadcast_arrays(k, a)
    k = k.ravel().astype(np.int64)
    a = a.ravel()
    if k.size and (k.min() < 0 or k.max() >= device.n_edges):
        raise IndexError(f"ring_index out of range 0..{device.n_edges - 1}")
    r = device.edge_radius_mm[k]
    out = np.empty((3, k.size))
    out[0] = r * np.cos(a)
    out[1] = r * np.sin(a)
    out[2] = device.edge_z_mm[k]
    return from_target_frame(target_pose(device), out)


def _arc_length_on_profile(pr, pz, ps, r, z) -> tuple[float, float]:
    """(distance, arc length) of the profile point closest to (r, z)."""
    best = (math.inf, 0.0)
    for i in range(len(pr) - 1):
        dr, dz = pr[i + 1] - pr[i], pz[i + 1] - pz[i]
        L2 = dr * dr + dz * dz
        t = 0.0 if L2 == 0 else ((r - pr[i]) * dr + (z - pz[i]) * dz) / L2
        t = min(1.0, max(0.0, t))
        d = math.hypot(pr[i] + t * dr - r, pz[i] + t * dz - z)
        if d < best[0]:
            best = (d, ps[i] + t * (ps[i + 1] - ps[i]))
    return best[0], best[1]


# --------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------

def device_names() -> list[str]:
    """Names of the bundled devices (``vrr_clinic/topography/data/devices/*.toml``)."""
    root = resources.files("vrr_clinic.topography") / "data" / "devices"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def _num(tbl: dict, key: str, what: str, default=None) -> float:
    if key not in tbl:
        if default is None:
            raise UserError(f"device file: missing {what}.{key}")
        return default
    v = tbl[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise UserError(f"device file: {what}.{key} must be a finite number, got {v!r}")
    return float(v)


#: largest camera image a device file may declare (pixels per side)
MAX_CAMERA_PX = 16384


def _parse_device(data: dict, origin: str) -> Device:
    dev = data.get("device", {})
    cam_t = data.get("camera")
    pl_t = data.get("placido")
    if cam_t is None or pl_t is None:
        raise UserError(f"device file {origin}: needs [camera] and [placido] tables")
    for tbl, nm in ((dev, "device"), (cam_t, "camera"), (pl_t, "placido")):
        if not isinstance(tbl, dict):
            raise UserError(f"device file {origin}: [{nm}] must be a table")
    wd = _num(dev, "working_distance_mm", "device")
    if not 1.0 <= wd <= 1000.0:
        raise UserError(f"device file: device.working_distance_mm = {wd:g} is outside "
                        "1..1000 mm")
    w = int(_num(cam_t, "width_px", "camera"))
    h = int(_num(cam_t, "height_px", "camera"))
    if w < 16 or h < 16:
        raise UserError("device file: camera image must be at least 16 x 16 px")
    if w > MAX_CAMERA_PX or h > MAX_CAMERA_PX:
        raise UserError(f"device file: camera image {w:.6g} x {h:.6g} px is larger than "
                        f"{MAX_CAMERA_PX} px per side")
    if "focal_px" in cam_t:
        fx = fy = _num(cam_t, "focal_px", "camera")
    elif "focal_length_mm" in cam_t:
        f_mm = _num(cam_t, "focal_length_mm", "camera")
        sw = _num(cam_t, "sensor_width_mm", "camera")
        sh = _num(cam_t, "sensor_height_mm", "camera", default=sw * h / w)
        fx, fy = f_mm * w / sw, f_mm * h / sh
    else:
        fx = _num(cam_t, "focal_x_px", "camera")
        fy = _num(cam_t, "focal_y_px", "camera")
    if not (1.0 <= fx <= 1e7 and 1.0 <= fy <= 1e7):
        raise UserError("device file: camera focal length must be 1..1e7 px")
    cx = _num(cam_t, "cx_px", "camera", default=(w - 1) / 2.0)
    cy = _num(cam_t, "cy_px", "camera", default=(h - 1) / 2.0)
    camera = Camera(w, h, fx, fy, cx, cy, -wd)

    zoff = _num(pl_t, "z_offset_mm", "placido", default=0.0)
    prof = pl_t.get("profile_mm")
    if not isinstance(prof, list) or len(prof) < 2:
        raise UserError("device file: placido.profile_mm needs at least two [radius, z] points")
    try:
        pr = [float(p[0]) for p in prof]
        pz = [float(p[1]) + zoff for p in prof]
    except (TypeError, ValueError, IndexError, KeyError):
        raise UserError("device file: placido.profile_mm must be a list of "
                        "[radius_mm, z_mm]") from None
    if any(not math.isfinite(v) for v in pr + pz) or min(pr) < 0:
        raise UserError("device file: placido.profile_mm has a negative or non-finite value")

    edges_r: list[float] = []
    edges_z: list[float] = []
    pols: list[int] = []
    edge_tables = pl_t.get("edge", [])
    if not isinstance(edge_tables, list) or not all(isinstance(e, dict) for e in edge_tables):
        raise UserError("device file: placido.edge must be an array of tables "
                        "([[placido.edge]])")
    if "edges_mm" in pl_t and not isinstance(pl_t["edges_mm"], list):
        raise UserError("device file: placido.edges_mm must be a list of [radius_mm, z_mm]")
    if len(pl_t.get("edges_mm", [])) + len(edge_tables) > 256 or len(prof) > 4096:
        raise UserError("device file: more than 256 ring edges or 4096 profile points")
    if "edges_mm" in pl_t:
        first = pl_t.get("first_polarity", "dark_to_bright")
        if not isinstance(first, str) or first not in _POLARITY_NAMES:
            raise UserError("device file: placido.first_polarity must be one of "
                            f"{list(_POLARITY_NAMES)}")
        p0 = _POLARITY_NAMES[first]
        for i, e in enumerate(pl_t["edges_mm"]):
            try:
                edges_r.append(float(e[0]))
                edges_z.append(float(e[1]) + zoff)
            except (TypeError, ValueError, IndexError, KeyError):
                raise UserError("device file: placido.edges_mm must be a list of "
                                "[radius_mm, z_mm]") from None
            pols.append(p0 if i % 2 == 0 else -p0)
    for e in edge_tables:
        edges_r.append(_num(e, "radius_mm", "placido.edge"))
        edges_z.append(_num(e, "z_mm", "placido.edge") + zoff)
        pol = e.get("polarity", "dark_to_bright")
        if not isinstance(pol, str) or pol not in _POLARITY_NAMES:
            raise UserError(f"device file: edge polarity must be one of {list(_POLARITY_NAMES)}")
        pols.append(_POLARITY_NAMES[pol])
    if len(edges_r) < 2:
        raise UserError("device file: the Placido target needs at least two ring edges")
    if not all(math.isfinite(v) for v in edges_r + edges_z):
        raise UserError("device file: a ring edge has a non-finite coordinate")
    if any(pols[i] == pols[i + 1] for i in range(len(pols) - 1)):
        raise UserError("device file: ring edge polarities must alternate")

    ps = [0.0]
    for i in range(len(pr) - 1):
        ps.append(ps[-1] + math.hypot(pr[i + 1] - pr[i], pz[i + 1] - pz[i]))
    s_edges = []
    for r, z in zip(edges_r, edges_z, strict=True):
        d, s = _arc_length_on_profile(pr, pz, ps, r, z)
        if d > 0.05:
            raise UserError(f"device file: ring edge ({r}, {z}) mm is {d:.2f} mm off the "
                            "target profile")
        s_edges.append(s)
    if any(s_edges[i + 1] <= s_edges[i] for i in range(len(s_edges) - 1)):
        raise UserError("device file: ring edges must be listed from the innermost outward")
    placido = Placido(
        profile_r_mm=tuple(pr),
        profile_z_mm=tuple(pz),
        edge_r_mm=tuple(edges_r),
        edge_z_mm=tuple(edges_z),
        edge_polarity=tuple(pols),
        dark_level=_levels(pl_t)[0],
        bright_level=_levels(pl_t)[1],
        edge_s_mm=tuple(s_edges),
    )
    if max(pz) >= 0:
        raise UserError("device file: the Placido target must lie in front of the eye (z < 0)")
    features = pl_t.get("features", "edges")
    if features not in ("edges", "band_centres"):
        raise UserError("device file: placido.features must be \"edges\" or \"band_centres\"")
    first_feature = int(_num(pl_t, "first_feature", "placido", default=0.0))
    if not 0 <= first_feature < len(edges_r) - 3:
        raise UserError("device file: placido.first_feature must leave at least 3 features")
    ap_t = data.get("aperture", {})
    ex_t = data.get("exam", {})
    for tbl, nm in ((ap_t, "aperture"), (ex_t, "exam")):
        if not isinstance(tbl, dict):
            raise UserError(f"device file {origin}: [{nm}] must be a table")
    ap_r = ap_z = None
    oor = (0.0, 0.0, 0.0, 0.0)
    if ap_t:
        ap_r = _num(ap_t, "radius_mm", "aperture")
        ap_z = _num(ap_t, "z_mm", "aperture") + zoff
        if not 0 < ap_r <= 200 or not ap_z < 0:
            raise UserError("device file: the aperture needs 0 < radius_mm <= 200 and must lie "
                            "in front of the eye (z < 0)")
        oor = (_tolerance(ap_t, "out_of_round_rel", 0.0, 0.05, "aperture"),
               _num(ap_t, "out_of_round_axis_deg", "aperture", default=0.0) % 180.0,
               _tolerance(ap_t, "out_of_round_rel_sd", 0.0, 0.05, "aperture"),
               _tolerance(ap_t, "out_of_round_axis_sd_deg", 0.0, 90.0, "aperture"))
    return Device(
        name=str(dev.get("name", origin)),
        description=str(dev.get("description", "")),
        camera=camera,
        placido=placido,
        working_distance_mm=wd,
        reference_radius_mm=_num(dev, "reference_radius_mm", "device", default=7.8),
        source=str(dev.get("source", "")),
        positioning_sd_mm=_tolerance(dev, "positioning_sd_mm", 0.003, 1.0),
        calibration_scale_sd=_tolerance(dev, "calibration_scale_sd", 5e-5, 0.05),
        repeatability=_repeatability(data.get("repeatability"), origin),
        aperture_radius_mm=ap_r,
        aperture_z_mm=ap_z,
        aperture_out_of_round_rel=oor[0],
        aperture_out_of_round_axis_deg=oor[1],
        aperture_out_of_round_rel_sd=oor[2],
        aperture_out_of_round_axis_sd_deg=oor[3],
        features=features,
        first_feature=first_feature,
        eye_distance_sd_mm=_tolerance(ex_t, "eye_distance_sd_mm", 0.0, 20.0, "exam"),
        eye_distance_range_mm=_tolerance(ex_t, "eye_distance_range_mm", 0.0, 40.0, "exam"),
        camera_offset_sd_mm=_tolerance(ex_t, "camera_offset_sd_mm", 0.0, 20.0, "exam"),
        focal_sd=_tolerance(ex_t, "focal_sd", 0.0, 0.5, "exam"),
        distance_rings=int(_tolerance(ex_t, "distance_rings", 0.0, 256.0, "exam")),
    )


def _levels(pl_t: dict) -> tuple[float, float]:
    dark = _num(pl_t, "dark_level", "placido", default=0.04)
    bright = _num(pl_t, "bright_level", "placido", default=1.0)
    if not 0.0 <= dark < bright:
        raise UserError(f"device file: placido.dark_level = {dark:g} must be >= 0 and below "
                        f"placido.bright_level = {bright:g}")
    return dark, bright


def _repeatability(table, origin: str):
    return Repeatability.from_table(table, f"device file {origin}")


def _tolerance(dev: dict, key: str, default: float, hi: float, table: str = "device") -> float:
    v = _num(dev, key, table, default=default)
    if not 0.0 <= v <= hi:
        raise UserError(f"device file: {table}.{key} = {v:g} is outside 0..{hi:g}")
    return float(v)


def load_device(name_or_path: str | Path | Device | None = None) -> Device:
    """Load a bundled device by name (``"default"``, ``"smartkc"``) or a device TOML file.

    ``None`` means ``"default"``; a :class:`Device` is returned unchanged. Raises
    :class:`~vrr_clinic.errors.UserError` for unknown names or malformed files.
    """
    if isinstance(name_or_path, Device):
        return name_or_path
    if name_or_path is None:
        name_or_path = "default"
    origin = str(name_or_path)
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise UserError(f"device file not found: {p}")
        try:
            text = p.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise UserError(f"device file {p} is not UTF-8 text") from None
        return _parse_text(text, origin)
    return _load_bundled(str(name_or_path))


@lru_cache(maxsize=16)
def _load_bundled(name: str) -> Device:
    res = resources.files("vrr_clinic.topography") / "data" / "devices" / f"{name}.toml"
    if not res.is_file():
        raise UserError(
            f"unknown device {name!r}; bundled: {', '.join(device_names())} (or a .toml path)"
        )
    return _parse_text(res.read_text(encoding="utf-8"), name)


def _parse_text(text: str, origin: str) -> Device:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"device file {origin} is not valid TOML: {exc}") from None
    return _parse_device(data, origin)

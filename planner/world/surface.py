"""The surface a cloud samples, as triangles: what the surface certificate keeps the robot away from.

A cloud's points are samples of surfaces; between them the sensor saw nothing, and uniform random samples leave holes
several times their mean spacing. The point certificate (``planner.world.cloud``) keeps every robot point r from every
sample, which closes holes up to about 1.4 r. The surface certificate adds triangles between neighbouring samples and
keeps the robot r from those too, so a hole whose neighbourhood triangles have edges up to h counts as closed.

Two estimates, one per kind of cloud:

- **Organized** (H, W, 3), a depth camera's pixel grid with NaN for no return (``grid_surface``): the two triangles of
  each 2 x 2 block of valid pixels (on a grid of ``stride`` pixels), kept when every pair of its corners agrees in
  range within ``jump`` x range x the pixel pitch x stride (a depth jump is an occlusion edge, not a surface) and no
  edge is longer than h.
- **Unorganized** (N, 3) (``cloud_surface``): around each sample, the fan of triangles to its ``k`` nearest
  neighbours within h, in the order of their angle about the local normal (the smallest principal axis of the
  neighbours), kept where consecutive neighbours are less than 180 degrees apart, the third edge is at most h, and
  the triangle's normal is within ``max_tilt`` of each corner's normal (a triangle across two facing surfaces, or
  across a box's edge, is not on either).

What the certificate then excludes: contact with any part of the sampled surfaces that lies within r of those
triangles or of the samples. A hole is closed when the triangles span it (its rim's samples are within h of each
other and among each other's nearest neighbours); wider holes, surfaces no sensor saw, and concave corners cut by no
triangle keep only the point certificate's r. What it costs: a gap narrower than h between two separate objects, when
their samples are mutual neighbours with agreeing normals, is closed too (the fans make that rare for facing
surfaces); and a triangle the robot crosses at a path's endpoint is not surface (the robot is there) and is dropped
(``drop_crossing``).

Dense clouds are triangulated on a subset (one sample per cubic cell, ``triangulation_cell``), so the triangle count
stays in the tens of thousands: every sample stays in the certificate as a point, and the subset's triangles only
close the holes.

``solve`` gets the organized estimate from ``DepthView`` s (a depth camera's organized cloud and its centre): the
certificate looks the cloud points near a path up in their views (``PixelIndex``) and triangulates those pixels'
grid, so no 640 x 480 image is triangulated whole.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import coal
import numpy as np
import pinocchio as pin
from scipy.spatial import cKDTree

from .. import validate
from ..errors import InputError
from ..robot.arm import Robot
from ..robot.geometry import bvh_of
from .cloud import estimate_radius, near_bodies, point_tree, voxel_representatives

EDGE_PER_SPACING = 3.0  # h = this x the 90th percentile of nearest-neighbour spacing (of the triangulated samples)
EDGE_BOUNDS = (0.005, 0.06)  # m: h is kept within these
NORMAL_NEIGHBOURS = 10  # a sample's normal: the smallest principal axis of its nearest this many within h
MAX_SURFACE_SAMPLES = 15_000  # above this the triangulation takes one sample per cell (``triangulation_cell``)


@dataclass(frozen=True, eq=False)
class DepthView:
    """One depth camera's view for ``solve``: ``points`` (H, W, 3) m in the robot's base frame, NaN where there was no
    return (``cloud_from_depth`` gives them), and ``origin`` (3,) the camera centre in the same frame.

    Planning uses its valid pixels as cloud points, as it would the flattened cloud; the surface certificate uses its
    pixel grid (``grid_surface``: the triangles of neighbouring pixels whose ranges from ``origin`` agree) instead of
    a surface estimated from the points. Both are kept read-only copies (float64; a pixel with any non-finite
    coordinate is no return), so the view a plan certified cannot change under it."""

    points: np.ndarray
    origin: np.ndarray
    valid: np.ndarray = field(init=False, repr=False)  # (H, W) bool: the pixels with a return

    def __post_init__(self):
        try:
            P = np.array(self.points, dtype=float)
            o = np.array(self.origin, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InputError(f"DepthView needs points (H, W, 3) and origin (3,) as numbers in m: {exc}") from exc
        if P.ndim != 3 or P.shape[2] != 3 or P.shape[0] < 2 or P.shape[1] < 2:
            raise InputError(
                f"DepthView.points must be an organized cloud (H, W, 3) with H, W >= 2 (NaN: no return); got shape "
                f"{P.shape}; an unorganized (N, 3) cloud goes to solve as it is"
            )
        if o.shape != (3,) or not np.all(np.isfinite(o)):
            raise InputError(f"DepthView.origin must be the camera centre, 3 finite coordinates in m; got {o.tolist()}")
        valid = np.isfinite(P).all(axis=2)
        if not valid.any():
            raise InputError(f"DepthView.points has no valid pixel: all {P.shape[0]}x{P.shape[1]} are no return")
        P[~valid] = np.nan
        far = np.zeros_like(valid)
        far[valid] = validate.beyond_workspace(P[valid])
        if far.any():
            row, col = (int(i[0]) for i in np.nonzero(far))
            raise InputError(
                f"DepthView.points has {int(far.sum())} pixel(s) farther than {validate.WORKSPACE_BOUND_M:g} m from "
                f"the robot base, e.g. pixel (row {row}, column {col}) = {P[row, col].tolist()}: make no-return "
                "pixels NaN"
            )
        for name, value in (("points", P), ("origin", o), ("valid", valid)):
            value.flags.writeable = False
            object.__setattr__(self, name, value)

    def __repr__(self) -> str:
        H, W = self.valid.shape
        return f"DepthView({W}x{H}, {int(self.valid.sum())} valid pixels, origin {np.round(self.origin, 4).tolist()})"

    def flat(self) -> np.ndarray:
        """(N, 3) the valid pixels' points, row by row: the cloud ``solve`` plans against."""
        return self.points[self.valid]

    def keep(self, mask) -> DepthView:
        """This view with only the pixels ``mask`` keeps: (N,) bool over ``flat()``'s points, or (H, W) bool over the
        pixels; the others become no return (e.g. an object taken out of the scene, the robot filtered out)."""
        mask = np.asarray(mask)
        n, shape = int(self.valid.sum()), self.valid.shape
        if mask.dtype != bool or mask.shape not in ((n,), shape):
            raise InputError(
                f"DepthView.keep needs a bool mask of shape ({n},) (the valid pixels, as flat() orders them) or "
                f"{shape} (the pixels); got {mask.dtype} of shape {mask.shape}"
            )
        kept = self.valid.copy()
        if mask.shape == shape:
            kept &= mask
        else:
            kept[self.valid] = mask
        points = np.where(kept[..., None], self.points, np.nan)
        return DepthView(points, self.origin)


def split_views(pointcloud) -> tuple[object, tuple[DepthView, ...]]:
    """(points, views) of what ``solve`` takes as its cloud: a ``DepthView`` or a list / tuple of them (unorganized
    (N, 3) arrays may be among them) gives the flattened valid pixels (then the arrays' rows) and the views; anything
    else is returned as it is, with no views."""
    if isinstance(pointcloud, DepthView):
        return pointcloud.flat(), (pointcloud,)
    if not isinstance(pointcloud, list | tuple) or not any(isinstance(v, DepthView) for v in pointcloud):
        return pointcloud, ()
    views = tuple(v for v in pointcloud if isinstance(v, DepthView))
    rest = []
    for i, item in enumerate(pointcloud):
        if isinstance(item, DepthView):
            continue
        if np.ndim(item) == 3:
            raise InputError(
                f"pointcloud[{i}] is an organized array of shape {np.shape(item)}: give it as "
                "planner.DepthView(points, origin) (origin: the camera centre), or flatten it to (N, 3)"
            )
        rest.append(validate.cloud(item, f"pointcloud[{i}]"))
    return np.vstack([v.flat() for v in views] + rest), views


class PixelIndex:
    """Which pixel of which ``DepthView`` holds a point: how the surface certificate gets from the cloud points near
    a path back to the grid they came from (the cloud ``solve`` certifies is the views' valid pixels less the self
    filter's and those beyond reach, so the points, bit for bit, are the key). One sort of the views' valid pixels;
    read-only after it, so threads may share it."""

    def __init__(self, views):
        self.views = tuple(views)
        pixels = [np.flatnonzero(v.valid.ravel()) for v in self.views]
        self._points = np.vstack([v.flat() for v in self.views])
        self._view = np.repeat(np.arange(len(self.views)), [len(p) for p in pixels])
        self._pixel = np.concatenate(pixels)
        keys = _point_keys(self._points)
        self._order = np.argsort(keys)
        self._keys = keys[self._order]
        self.pitch = []  # each view's pixel angle (rad), from every k-th row (32 rows at most: the median settles)
        for v in self.views:
            rows = v.points[:: max(1, len(v.points) // 32)]
            self.pitch.append(_pixel_pitch(rows, np.linalg.norm(rows - v.origin, axis=2), v.origin))

    def lookup(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(view, pixel, row): for each pixel whose point is one of ``points`` (M, 3), its view's index, its flat index
        in that view (row-major) and the row of ``points`` it matched (a point two pixels share matches both)."""
        points = np.ascontiguousarray(points, dtype=float)
        q = _point_keys(points)
        lo = np.searchsorted(self._keys, q, "left")
        count = np.searchsorted(self._keys, q, "right") - lo
        row = np.repeat(np.arange(len(points)), count)
        first = np.repeat(np.cumsum(count) - count, count)
        found = self._order[np.repeat(lo, count) + np.arange(len(row)) - first]
        same = (self._points[found] == points[row]).all(axis=1)  # a key two points share: only the equal one
        found, row = found[same], row[same]
        return self._view[found], self._pixel[found], row

    def grid_surface(
        self, points: np.ndarray, edge: float, *, radius: float = 0.0, jump: float = 5.0
    ) -> tuple[Surface, np.ndarray]:
        """(the ``grid_surface`` of the pixels whose points are ``points``, every view's in one ``Surface``; (M,) bool:
        the points no view holds). Each view is triangulated on the bounding box of those pixels, the others NaN, at
        the pitch of the whole view (a block is a triangle pair only where all four corners are among the points).
        As in ``cloud_surface``, a triangle whose circumradius is at most ``radius`` (r, m) is left to the points:
        it lies within r of its corners (on a dense camera, most do)."""
        view, pixel, row = self.lookup(points)
        rest = np.ones(len(points), dtype=bool)
        rest[row] = False
        parts = []
        for k, v in enumerate(self.views):
            mine = pixel[view == k]
            if not len(mine):
                continue
            r, c = np.divmod(mine, v.points.shape[1])
            r0, c0 = r.min(), c.min()
            G = np.full((r.max() - r0 + 1, c.max() - c0 + 1, 3), np.nan)
            G[r - r0, c - c0] = v.points[r, c]
            if min(G.shape[:2]) >= 2:
                grid = grid_surface(G, edge, jump=jump, pitch=self.pitch[k], origin=v.origin)
                T = grid.triangles()
                *_, uncovered = _triangle_terms(T[:, 0], T[:, 1], T[:, 2], radius)
                parts.append(Surface(grid.vertices, grid.faces[uncovered], grid.edge))
        return merge_surfaces(parts, edge), rest


def _point_keys(P: np.ndarray) -> np.ndarray:
    """(N,) uint64: a hash of each row's float64 bits (splitmix64 rounds over the three coordinates)."""
    bits = np.ascontiguousarray(P, dtype=np.float64).view(np.uint64).reshape(-1, 3)
    key = np.zeros(len(bits), dtype=np.uint64)
    for k in range(3):
        x = key ^ bits[:, k]
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        key = x ^ (x >> np.uint64(31))
    return key


def merge_surfaces(surfaces, edge: float = 0.0) -> Surface:
    """One ``Surface`` of several (their vertices stacked, the faces renumbered), its edge the largest."""
    surfaces = [s for s in surfaces if len(s.vertices)]
    if len(surfaces) == 1:
        return surfaces[0]
    if not surfaces:
        return empty_surface(edge)
    offsets = np.cumsum([0] + [len(s.vertices) for s in surfaces[:-1]])
    return Surface(
        np.vstack([s.vertices for s in surfaces]),
        np.vstack([s.faces + o for s, o in zip(surfaces, offsets)]),
        max(s.edge for s in surfaces),
    )


@dataclass(frozen=True)
class Surface:
    """Triangles over cloud samples: ``vertices`` (V, 3) real cloud points, ``faces`` (F, 3) indices into them, and
    the largest edge ``edge`` (h, m) the estimate allowed."""

    vertices: np.ndarray
    faces: np.ndarray
    edge: float

    def __len__(self) -> int:
        return len(self.faces)

    def triangles(self) -> np.ndarray:
        """(F, 3, 3) corner coordinates."""
        return self.vertices[self.faces]


def empty_surface(edge: float = 0.0) -> Surface:
    return Surface(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), float(edge))


def estimate_edge(points: np.ndarray, tree: cKDTree | None = None) -> float:
    """h (m): ``EDGE_PER_SPACING`` x the 90th percentile of nearest-neighbour spacing, within ``EDGE_BOUNDS``. On
    uniform random samples of density rho (per m^2) the 90th percentile is sqrt(2.3 / (pi rho)): 1.9 cm at 2,000/m^2
    (h 5.7 cm), 6 mm at 20,000/m^2 (h 1.8 cm)."""
    spacing = estimate_radius(points, lower=1e-4, upper=1.0, tree=tree) / 0.75
    return float(np.clip(EDGE_PER_SPACING * spacing, *EDGE_BOUNDS))


def edge_for_radius(radius: float) -> float:
    """h (m) for a point certificate of radius r: r is 0.75 x the 90th-percentile spacing (``estimate_radius``),
    so h = ``EDGE_PER_SPACING`` x r / 0.75, within ``EDGE_BOUNDS``."""
    return float(np.clip(EDGE_PER_SPACING * radius / 0.75, *EDGE_BOUNDS))


def triangulation_cell(points: np.ndarray, edge: float, limit: int = MAX_SURFACE_SAMPLES) -> float | None:
    """The cell (m) of the subset the triangulation runs on, or None for every sample: cells of at least h / 3,
    grown until at most ``limit`` samples remain."""
    if len(points) <= limit:
        return None
    cell = edge / 3.0
    while len(voxel_representatives(points, cell)[0]) > limit:
        cell *= 1.25
    return cell


def cloud_surface(
    points: np.ndarray,
    edge: float | None = None,
    *,
    radius: float = 0.0,
    k: int | None = None,
    max_tilt: float = np.radians(45.0),
    tree: cKDTree | None = None,
    limit: int = MAX_SURFACE_SAMPLES,
) -> Surface:
    """The estimated surface of an unorganized cloud (N, 3): fans to each sample's ``k`` nearest neighbours within
    ``edge`` (h, m; None: ``estimate_edge``), see the module docstring; without the triangles the point certificate of
    ``radius`` (r, m) already covers."""
    points = np.asarray(points, dtype=float)
    if edge is not None and not (np.isfinite(edge) and edge > 0):
        raise InputError(f"surface edge h must be a positive length in m or None (estimate); got {edge}")
    if len(points) < 3:
        return empty_surface(edge or 0.0)
    h = estimate_edge(points, tree) if edge is None else float(edge)
    cell = triangulation_cell(points, h, limit)
    samples = points if cell is None else voxel_representatives(points, cell)[0]
    if cell is not None:
        h = max(h, 3.0 * cell)  # the subset's spacing: its triangles must reach across its cells
    k = neighbours_within(samples, h) if k is None else k
    return Surface(samples, _fans(samples, h, min(k, len(samples) - 1), max_tilt, radius), h)


def neighbours_within(points: np.ndarray, h: float, sample: int = 2000) -> int:
    """k for the fans: 1.2 x the samples expected within h of one, from the 90th-percentile spacing s (on uniform
    random samples of density rho, s^2 = 2.3 / (pi rho), so pi h^2 rho = 2.3 h^2 / s^2), within [12, 64]. With the
    estimated h = 3 s that is 25."""
    spacing = estimate_radius(points, lower=1e-5, upper=1.0, sample=sample) / 0.75
    return int(np.clip(np.ceil(1.2 * 2.3 * (h / spacing) ** 2), 12, 64))


def _fans(P: np.ndarray, h: float, k: int, max_tilt: float, radius: float = 0.0, sectors: int = 6) -> np.ndarray:
    """(F, 3) the fan triangles of every sample (each once), less those the point certificate already covers.

    Each sample's neighbours are the nearest within h in each of ``sectors`` equal angular sectors about its normal
    (the smallest principal axis of its 10 nearest): on a hole's rim the sectors facing the hole reach across it,
    where the k nearest would all lie on the rim's side. A triangle whose circumradius is at most ``radius`` lies
    within r of its corners: the point certificate holds it already."""
    n = len(P)
    dist, idx = point_tree(P).query(P, k=k + 1, distance_upper_bound=h)
    ok = np.isfinite(dist[:, 1:])  # the sample itself first
    idx = np.where(ok, idx[:, 1:], np.arange(n)[:, None])  # by distance, nearest first
    D = (P[idx] - P[:, None, :]).astype(np.float32)  # (N, k, 3), zero where no neighbour
    nearest = D[:, :NORMAL_NEIGHBOURS]  # the normal from the nearest few: the far ones may lie on another surface
    _, vectors = np.linalg.eigh(np.einsum("nki,nkj->nij", nearest, nearest))  # ascending: normal, tangent plane
    normal = vectors[:, :, 0]
    angle = np.arctan2(np.einsum("nki,ni->nk", D, vectors[:, :, 1]), np.einsum("nki,ni->nk", D, vectors[:, :, 2]))
    sector = np.floor((angle + np.pi) * (sectors / (2.0 * np.pi))).astype(np.int64).clip(0, sectors - 1)
    chosen = np.full((n, sectors), -1, dtype=np.int64)  # the nearest neighbour in each sector
    for s in range(sectors):
        hit = ok & (sector == s)
        first = np.argmax(hit, axis=1)
        chosen[:, s] = np.where(hit.any(axis=1), np.take_along_axis(idx, first[:, None], axis=1)[:, 0], -1)
    faces = []
    for s in range(sectors):  # sectors s and s + 1 (or s + 2 across an empty one): at most 180 degrees apart
        a, b, c = chosen[:, s], chosen[:, (s + 1) % sectors], chosen[:, (s + 2) % sectors]
        rows = np.arange(n)
        both = (a >= 0) & (b >= 0)
        faces.append(np.stack([rows[both], a[both], b[both]], axis=1))
        skip = (a >= 0) & (b < 0) & (c >= 0)
        faces.append(np.stack([rows[skip], a[skip], c[skip]], axis=1))
    F = np.concatenate(faces)
    cross, area2, bc, uncovered = _triangle_terms(P[F[:, 0]], P[F[:, 1]], P[F[:, 2]], radius)
    tilt_ok = np.ones(len(F), dtype=bool)  # the normal of each corner's own neighbourhood, not only the fan's
    for corner in range(3):
        tilt_ok &= np.abs(np.einsum("ij,ij->i", cross, normal[F[:, corner]])) >= np.cos(max_tilt) * area2
    keep = (bc <= h) & tilt_ok & (area2 > 1e-12) & uncovered
    return _unique_faces(F[keep], n)


def _triangle_terms(a: np.ndarray, b: np.ndarray, c: np.ndarray, radius: float):
    """Of the triangles with corners a, b, c (F, 3) each: (the normal ab x ac, twice the area, |bc|, whether the
    circumradius abc / (4 area) exceeds ``radius``: a triangle within r of its corners is the point certificate's)."""
    ab, ac, bc = b - a, c - a, c - b
    cross = np.cross(ab, ac)
    area2 = np.linalg.norm(cross, axis=1)
    lengths = np.linalg.norm(ab, axis=1) * np.linalg.norm(ac, axis=1) * np.linalg.norm(bc, axis=1)
    return cross, area2, np.linalg.norm(bc, axis=1), lengths > 2.0 * radius * area2


def _unique_faces(F: np.ndarray, n: int) -> np.ndarray:
    """Each triangle once, whichever sample's fan made it."""
    if len(F) == 0:
        return np.zeros((0, 3), dtype=np.int64)
    S = np.sort(F, axis=1).astype(np.int64)
    if n < 1 << 21:
        keys = (S[:, 0] << 42) | (S[:, 1] << 21) | S[:, 2]
        _, first = np.unique(keys, return_index=True)
    else:
        _, first = np.unique(S, axis=0, return_index=True)
    return S[np.sort(first)]


def grid_surface(
    organized: np.ndarray,
    edge: float,
    *,
    stride: int = 1,
    jump: float = 5.0,
    pitch: float | None = None,
    origin=None,
) -> Surface:
    """The surface of an organized cloud (H, W, 3) with NaN for no return: the triangles of each 2 x 2 block of
    valid pixels on a grid of ``stride``, kept when its corners' ranges (from ``origin``, the camera centre; None:
    the norm of the points, for a cloud in the camera frame) agree within ``jump`` x range x ``pitch`` x stride
    (``pitch``: the pixel's angle in rad; None: estimated from the grid) and every edge is at most ``edge`` (m)."""
    P = np.asarray(organized, dtype=float)
    if P.ndim != 3 or P.shape[2] != 3 or P.shape[0] < 2 or P.shape[1] < 2:
        raise InputError(f"an organized cloud must be (H, W, 3) with H, W >= 2; got {P.shape}")
    if not (np.isfinite(edge) and edge > 0):
        raise InputError(f"surface edge h must be a positive length in m; got {edge}")
    if isinstance(stride, bool) or not isinstance(stride, int | np.integer) or stride < 1:
        raise InputError(f"stride must be an int >= 1 (pixels); got {stride!r}")
    G = P[::stride, ::stride]
    H, W = G.shape[:2]
    o = np.zeros(3) if origin is None else np.asarray(origin, dtype=float).reshape(3)
    rng = np.linalg.norm(G - o, axis=2)  # NaN where no return
    valid = np.isfinite(rng)
    if pitch is None:
        pitch = _pixel_pitch(G, rng, o) / stride
    tol = jump * pitch * stride * rng  # per pixel: what a surface at up to ~80 degrees from the ray spans
    ids = np.full((H, W), -1, dtype=np.int64)
    ids[valid] = np.arange(int(valid.sum()))
    vertices = G[valid]
    corners = [(slice(0, -1), slice(0, -1)), (slice(0, -1), slice(1, None)), (slice(1, None), slice(0, -1))]
    corners_b = [(slice(1, None), slice(1, None)), (slice(1, None), slice(0, -1)), (slice(0, -1), slice(1, None))]
    faces = []
    for tri in (corners, corners_b):
        I = np.stack([ids[c] for c in tri], axis=-1).reshape(-1, 3)
        R = np.stack([rng[c] for c in tri], axis=-1).reshape(-1, 3)
        T = np.stack([tol[c] for c in tri], axis=-1).reshape(-1, 3)
        good = (I >= 0).all(axis=1)
        I, R, T = I[good], R[good], T[good]
        spread = R.max(axis=1) - R.min(axis=1)
        I = I[spread <= T.min(axis=1)]
        V = vertices[I]
        longest = np.max([np.linalg.norm(V[:, a] - V[:, b], axis=1) for a, b in ((0, 1), (1, 2), (2, 0))], axis=0)
        faces.append(I[longest <= edge])
    return Surface(vertices, np.concatenate(faces).astype(np.int64), float(edge))


def _pixel_pitch(G: np.ndarray, rng: np.ndarray, origin: np.ndarray) -> float:
    """The median angle (rad) between horizontally neighbouring rays of valid pixels."""
    a, b = G[:, :-1] - origin, G[:, 1:] - origin
    both = np.isfinite(rng[:, :-1]) & np.isfinite(rng[:, 1:])
    if not both.any():
        return 1e-3
    cos = np.einsum("ij,ij->i", a[both], b[both]) / (rng[:, :-1][both] * rng[:, 1:][both])
    return float(np.median(np.arccos(np.clip(cos, -1.0, 1.0))))


def drop_crossing(surface: Surface, robot: Robot, configurations, margin: float = 0.0) -> Surface:
    """The surface without the triangles the robot's bodies meet (within ``margin``) at any of the configurations:
    where the robot stands is free space, so a triangle through it spans a gap, not a surface."""
    if not len(surface):
        return surface
    near = np.zeros(len(surface.vertices), dtype=bool)
    for q in configurations:
        near |= near_bodies(robot, np.asarray(q, dtype=float), surface.vertices, margin + surface.edge)
    candidates = np.flatnonzero(near[surface.faces].all(axis=1))  # a face the robot meets: corners within h of it
    if not len(candidates):
        return surface
    bvh = bvh_of(surface.vertices, surface.faces[candidates], coal.BVHModelOBB)
    identity = coal.Transform3s()
    request = coal.CollisionRequest()
    request.num_max_contacts = len(surface.faces)
    request.security_margin = margin
    data = robot.model.createData()
    geometry_data = pin.GeometryData(robot.collision_model)
    crossed: set[int] = set()
    for q in configurations:
        pin.framesForwardKinematics(robot.model, data, robot.pin_q(np.asarray(q, dtype=float)))
        pin.updateGeometryPlacements(robot.model, data, robot.collision_model, geometry_data)
        for mesh, M in zip(robot.geometry.obb_trees, geometry_data.oMg):
            result = coal.CollisionResult()
            if coal.collide(mesh, coal.Transform3s(M.rotation, M.translation), bvh, identity, request, result):
                crossed.update(int(result.getContact(i).b2) for i in range(result.numContacts()))
    if not crossed:
        return surface
    keep = np.ones(len(surface.faces), dtype=bool)
    keep[candidates[list(crossed)]] = False
    return Surface(surface.vertices, surface.faces[keep], surface.edge)


@dataclass(frozen=True)
class SurfaceSettings:
    """How the surface certificate estimates the sensed surface (``planner.world.surface``)."""

    edge: float | None = None  # m, h: the longest triangle edge; None: 3 x the cloud's 90th-percentile spacing
    neighbours: int | None = None  # k: each sample's fan picks from its k nearest within h (the nearest in each
    # sector); None: as many as a uniform sampling of the cloud's spacing puts within h (``neighbours_within``)
    max_tilt: float = 45.0  # degrees: a triangle's normal may turn this far from its sample's (PCA of the fan)

    def __post_init__(self):
        if self.edge is not None and not (np.isfinite(self.edge) and self.edge > 0):
            raise InputError(f"SurfaceSettings.edge must be None (estimate) or a length > 0 in m; got {self.edge}")
        k = self.neighbours
        if k is not None and (isinstance(k, bool) or not isinstance(k, int) or k < 3):
            raise InputError(f"SurfaceSettings.neighbours must be None (from the spacing) or an int >= 3; got {k!r}")
        if not (np.isfinite(self.max_tilt) and 0 < self.max_tilt <= 90):
            raise InputError(f"SurfaceSettings.max_tilt must be in (0, 90] degrees; got {self.max_tilt}")


def near_path(robot: Robot, pieces, cloud: np.ndarray, tree: cKDTree, within: float, step: float, lever) -> np.ndarray:
    """(M,) indices of the cloud points that come within ``within`` (m) of the robot somewhere along the polylines
    ``pieces`` (each (K, n)), and some more: each body's bounding sphere plus ``within + 2 step``, at the places
    where its centre has moved ``step`` (m) since the last kept (``lever``: the robot's lever arms, which bound the
    motion between the configurations the centres are taken at, at most ``step`` apart). One batched FK, one ball
    query."""
    Q = []
    for piece in pieces:
        piece = np.asarray(piece, dtype=float)
        Q.append(piece[:1])
        for qa, qb in zip(piece[:-1], piece[1:]):
            steps = max(1, int(np.ceil(float(np.abs(qb - qa) @ lever) / step)))
            Q.append(qa + (np.arange(1, steps + 1) / steps)[:, None] * (qb - qa))
    T, _, _ = robot.batch_kinematics(np.vstack(Q))  # (B, K, 4, 4)
    centres, radii = [], []
    for k, body in enumerate(robot.bodies_info):
        c, r = body.bounding_sphere
        C = T[:, k, :3, :3] @ np.asarray(c, dtype=float) + T[:, k, :3, 3]  # (B, 3)
        last = C[0]
        kept = [last]
        for x in C[1:]:
            if np.linalg.norm(x - last) > step:
                kept.append(x)
                last = x
        centres.extend(kept)
        radii.extend([r + within + 2.0 * step] * len(kept))  # step: the motion between samples, and to the last kept
    found = tree.query_ball_point(np.array(centres), np.array(radii))
    return np.unique(np.concatenate([np.asarray(f, dtype=np.int64) for f in found]))

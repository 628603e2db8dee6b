"""Point clouds as obstacles: exact robot-vs-cloud queries, the cloud radius, downsampling, the self filter.

A cloud samples surfaces seen by sensors; what lies between its points is not seen. The certificate
(DESIGN §7): a path is certified with cloud radius r when every point of the robot stays at least r
from every cloud point along the whole path. That excludes contact with any surface of which every
point lies within r of a sample (on a flat face: samples up to about 1.4 r apart).

Exact queries use one coal OBB tree over the cloud, built once per solve: each point is a degenerate
triangle, so coal's collision of a robot mesh (an OBB tree too) with the cloud at a security margin m
says exactly whether some point lies within m of the mesh surface. Boolean margin queries are all the
certificate needs, and an OBB tree builds in 60 % of an OBBRSS tree's time and answers them 1.5-3x faster
(measured at 130k points), so no distance tree is built. A point inside a body is not near its surface,
so the sign comes from libigl on the few points within the bodies' bounding spheres, where it is needed:
at isolated configurations (``signed_clearance``, ``valid``). Along a path that starts free, a point can
only enter a body by crossing its surface, so conservative advancement needs the surface alone.

Clouds larger than ``max_points`` are reduced to one point per voxel cell before the BVHs are built;
every point lies within ``slack`` of its cell's representative, and ``slack`` is subtracted from every
distance, so the bound still holds for every original point (a structure that certifies the full cloud).
Clouds larger than ``GROUP_ABOVE`` points (dense samplings, depth cameras) go into the tree as triangles of three points
of one cubic cell (side twice the 90th percentile of the spacing, at most 1.3 cm): a triangle holds its points, so no
triangle within m of the robot still means no point within m (the queries only become conservative, by less
than a cell, and on a sampled surface the triangles lie on it), and the tree holds 2.3x fewer triangles.
A hit on a triangle is not taken for a point's contact: the exact check on the points decides, as with
representatives.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin
from scipy.spatial import cKDTree

from ..cache import Cache
from ..errors import InputError
from ..robot.arm import Robot
from ..robot.geometry import bvh_of, lever_arms
from ..scratch import PerThread

MAX_EXACT_POINTS = 600_000  # above this the BVHs hold one point per voxel cell (slack > 0)
GROUP_ABOVE = 50_000  # above this the BVH holds triangles of three points of one cell (a 20k/m^2 MBM cloud,
# 68k-130k points: the tree builds in 0.10 s, not 0.20 s; MBM 0001-0004 median 1.05 -> 1.00 s, p95 4.4 -> 3.7 s)


def point_tree(points: np.ndarray) -> cKDTree:
    """A k-d tree over the points, built by sliding midpoints (no median balancing): half the build time at
    500k points, queries as fast (measured)."""
    return cKDTree(points, balanced_tree=False, compact_nodes=False)


def voxel_downsample(points: np.ndarray, cell: float) -> tuple[np.ndarray, float]:
    """(M, 3) means of the points in each cubic cell of side ``cell`` (m), and the slack (m): the largest
    distance from a point to its cell's mean (at most cell * sqrt(3) / 2)."""
    if not cell > 0:
        raise InputError(f"voxel cell must be a positive length in m; got {cell}")
    if len(points) == 0:
        return np.zeros((0, 3)), 0.0
    _, inverse, counts = _cells(points, cell)
    means = np.stack([np.bincount(inverse, weights=points[:, i], minlength=len(counts)) for i in range(3)], axis=1)
    means /= counts[:, None]
    slack = float(np.linalg.norm(points - means[inverse], axis=1).max())
    return means, slack


def voxel_representatives(points: np.ndarray, cell: float) -> tuple[np.ndarray, float]:
    """(M, 3) one cloud point per occupied cell of side ``cell`` (m), and the slack (m): the largest distance
    from a point to its cell's representative. Representatives are real points, so a contact found with one
    is a contact with the cloud."""
    first, inverse, _ = _cells(points, cell)
    reps = points[first]
    return reps, float(np.linalg.norm(points - reps[inverse], axis=1).max())


def _cells(points: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Occupied cubic cells of side ``cell``: (first point of each (M,), cell of each point (N,), counts (M,)).
    Cells are keyed by one int64, 21 bits per axis (2 M cells a side)."""
    ijk = np.floor(points / cell).astype(np.int64)
    ijk -= ijk.min(0)
    keys = (ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2]
    _, first, inverse, counts = np.unique(keys, return_index=True, return_inverse=True, return_counts=True)
    return first, inverse.ravel(), counts


def estimate_radius(
    points: np.ndarray, lower: float = 0.002, upper: float = 0.03, sample: int = 20_000, tree: cKDTree | None = None
) -> float:
    """A cloud radius r (m) from the cloud's spacing: 0.75 x the 90th percentile of nearest-neighbour
    distances (on at most ``sample`` points), bounded to [lower, upper]. 5,000 points gave r within 1 % of
    20,000 in a quarter of the time (3-15 ms instead of 10-57 ms on MBM clouds), yet moved two 2k/m^2 paths
    onto true surfaces through holes near goals 3-6 mm from them (bookshelf_small 0004, cage 0009): kept at 20,000.

    On a face sampled on a grid of spacing a, every surface point lies within 0.71 a of a sample; the
    90th percentile of the spacing stands for a where the sampling is sparser than average."""
    if len(points) < 2:
        return lower
    return float(np.clip(0.75 * _SPACINGS(ByContent(points, sample, tree=tree)), lower, upper))


class ByContent:
    """A cloud (and the settings that go with it) as a cache key: equal when the points are, bit for bit (a 128-bit
    BLAKE2 digest of their bytes, about 1 ms per 100k points). The stages of one task give each call the same cloud;
    what depends on the points alone is then built once (``_nearest_spacing``, ``_point_shape``)."""

    __slots__ = ("_digest", "extra", "points", "tree")

    def __init__(self, points: np.ndarray, *extra, tree: cKDTree | None = None):
        self.points = np.ascontiguousarray(points, dtype=float)
        self.extra = extra
        self.tree = tree  # a k-d tree over the points, if the caller has one (not part of the key)
        digest = hashlib.blake2b(self.points.tobytes(), digest_size=16).digest()
        self._digest = (digest, self.points.shape, extra)

    def __hash__(self) -> int:
        return hash(self._digest)

    def __eq__(self, other) -> bool:
        return isinstance(other, ByContent) and self._digest == other._digest

    def kept(self) -> np.ndarray:
        """The points as a read-only copy, for a cache entry that holds them (the caller may change its own array
        later). The key itself then lets go of them and of any tree: it compares by digest alone."""
        points = np.array(self.points)
        points.flags.writeable = False
        self.points = self.tree = None
        return points


def _nearest_spacing(key: ByContent) -> float:
    """The 90th percentile of nearest-neighbour distances (m) on at most ``sample`` of the points (fixed draw)."""
    points, (sample,), tree = key.points, key.extra, key.tree
    key.points = key.tree = None  # the cache keeps the key (its digest), not the cloud
    rng = np.random.default_rng(0)
    query = points if len(points) <= sample else points[rng.choice(len(points), sample, replace=False)]
    d, _ = (point_tree(points) if tree is None else tree).query(query, k=2)
    return float(np.percentile(d[:, 1], 90))


_SPACINGS: Cache[ByContent, float] = Cache(_nearest_spacing, "cloud spacings by content", maxsize=16)


def filter_robot(cloud: np.ndarray, robot: Robot, q: np.ndarray, padding: float = 0.02) -> np.ndarray:
    """The cloud without the points within ``padding`` (m) of the robot at q: a camera sees the arm
    (MoveIt's self filter does the same). Exact: libigl signed distance to the robot's meshes, on the
    points inside the bodies' padded bounding spheres only."""
    from .. import validate

    cloud = validate.points(cloud, "cloud") if len(cloud) else np.zeros((0, 3))
    return cloud[~robot_points(cloud, robot, q, padding)]


def robot_points(cloud: np.ndarray, robot: Robot, q: np.ndarray, padding: float = 0.02) -> np.ndarray:
    """(N,) bool: the points of ``cloud`` (N, 3) within ``padding`` (m) of the robot at q, which ``filter_robot``
    removes (a mask, so that a ``DepthView`` can drop the same pixels: ``view.keep(~mask)``)."""
    q = robot.check_q(q, "q")
    if not padding >= 0:
        raise InputError(f"padding must be >= 0 m; got {padding}")
    near = near_bodies(robot, q, cloud, padding)
    inside = np.zeros(len(cloud), dtype=bool)
    if near.any():
        inside[near] = robot.geometry.within(q, cloud[near], padding)
    return inside


def within_reach(robot: Robot, points: np.ndarray, margin: float) -> np.ndarray:
    """(N,) bool: points that some configuration of the robot could bring within ``margin`` (m) of it.

    Each root joint's origin is fixed, and ``lever_arms`` bounds the distance from it to every point
    downstream, whatever q; bodies on no joint are fixed. Points outside all those spheres (plus the
    margin) can never come within ``margin`` of the robot, so dropping them changes no certificate."""
    chain = robot.chain
    if not len(points):
        return np.zeros(0, dtype=bool)
    if any(p < 0 and not chain.revolute[j] for j, p in enumerate(chain.parents)):
        return np.ones(len(points), dtype=bool)  # a prismatic root moves its pivot: no fixed sphere
    lever = lever_arms(robot)
    spheres = [(chain.T_parent_joint[j][:3, 3], lever[j]) for j, p in enumerate(chain.parents) if p < 0]
    for k, body in enumerate(robot.bodies_info):
        if chain.body_joint[k] < 0:
            T = chain.T_joint_body[k]
            c, r = body.bounding_sphere
            spheres.append((T[:3, :3] @ c + T[:3, 3], r))
    keep = np.zeros(len(points), dtype=bool)
    for centre, radius in spheres:
        keep |= np.linalg.norm(points - centre, axis=1) <= radius + margin
    return keep


def near_bodies(
    robot: Robot, q: np.ndarray, points: np.ndarray, margin: float, tree: cKDTree | None = None
) -> np.ndarray:
    """(N,) bool: points within ``margin`` of some body's bounding sphere at q. With a k-d tree over the
    points, ball queries; without, vectorised sphere tests in chunks (building a tree for one query costs
    more than K sphere tests, measured at 1M points)."""
    near = np.zeros(len(points), dtype=bool)
    spheres = [
        (T[:3, :3] @ b.bounding_sphere[0] + T[:3, 3], b.bounding_sphere[1] + margin)
        for T, b in zip(robot.body_poses(q), robot.bodies_info)
    ]
    if tree is not None:
        for centre, radius in spheres:
            near[tree.query_ball_point(centre, radius)] = True
        return near
    for start in range(0, len(points), 200_000):
        chunk = points[start : start + 200_000]
        hit = np.zeros(len(chunk), dtype=bool)
        for centre, radius in spheres:
            hit |= np.einsum("ij,ij->i", chunk - centre, chunk - centre) <= radius * radius
        near[start : start + len(chunk)] = hit
    return near


def winding_number(V: np.ndarray, F: np.ndarray, p: np.ndarray) -> float:
    """Generalised winding number of the closed mesh (V, F) at p (3,): 1 inside, 0 outside (Van Oosterom
    and Strackee's solid angle per triangle). A few microseconds for a 300-face mesh, where libigl's call
    costs ~0.3 ms (it builds its tree each time)."""
    a, b, c = V[F[:, 0]] - p, V[F[:, 1]] - p, V[F[:, 2]] - p
    la, lb, lc = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1), np.linalg.norm(c, axis=1)
    det = np.einsum("ij,ij->i", a, np.cross(b, c))
    dot = la * lb * lc + np.einsum("ij,ij->i", a, b) * lc + np.einsum("ij,ij->i", b, c) * la
    dot += np.einsum("ij,ij->i", c, a) * lb
    return float(np.arctan2(det, dot).sum() / (2.0 * np.pi))


def point_triangles(points: np.ndarray, cell: float | None = None) -> np.ndarray:
    """(M, 3) point indices: with ``cell`` None, one degenerate triangle (i, i, i) per point (exact margin
    queries); else the points of each cubic cell of side ``cell`` (m) in triangles of three (the last of a cell
    repeats a vertex when its points do not divide by three): every triangle lies within its cell."""
    n = len(points)
    if cell is None or n == 0:
        return np.repeat(np.arange(n)[:, None], 3, axis=1)
    _, inverse, counts = _cells(points, cell)
    order = np.argsort(inverse, kind="stable")  # the points cell by cell
    group = inverse[order]
    rank = np.arange(n) - np.repeat(np.cumsum(counts) - counts, counts)  # position within its cell
    per_cell = (counts + 2) // 3
    triangle = (np.cumsum(per_cell) - per_cell)[group] + rank // 3
    out = np.full((int(per_cell.sum()), 3), -1, dtype=np.int64)
    out[triangle, rank % 3] = order
    for k in (1, 2):  # short triangles repeat their previous vertex
        out[:, k] = np.where(out[:, k] < 0, out[:, k - 1], out[:, k])
    return out


def _object_sphere(shape) -> tuple[np.ndarray, float]:
    """Centre (3,) and radius (m) of a sphere enclosing a coal shape, in the shape's frame."""
    if isinstance(shape, coal.Box):
        return np.zeros(3), float(np.linalg.norm(shape.halfSide))
    if isinstance(shape, coal.Sphere):
        return np.zeros(3), float(shape.radius)
    if isinstance(shape, coal.Cylinder):
        return np.zeros(3), float(np.hypot(shape.radius, shape.halfLength))
    vertices = np.asarray(shape.points(), dtype=float).reshape(-1, 3)
    centre = 0.5 * (vertices.min(0) + vertices.max(0))
    return centre, float(np.linalg.norm(vertices - centre, axis=1).max())


@dataclass
class _Scratch:
    """One thread's working data for ``CloudCollision``: FK, placements, collision results, a request."""

    data: pin.Data
    geometry_data: pin.GeometryData
    broadphase_data: pin.GeometryData
    surfaces_data: pin.GeometryData
    collision_request: coal.CollisionRequest
    broadphase_security: float | None = None  # the margin last set on the broadphase requests


@dataclass(frozen=True)
class _PointShape:
    """What ``CloudCollision`` builds from the points alone: the points its trees hold (the cloud, or one per voxel
    cell with ``slack``), a k-d tree over them when they are not the cloud, their triangles (grouped by cell or not)
    and the OBB tree of those (margin queries from any shape). Read-only, so calls and threads share it."""

    points: np.ndarray
    slack: float
    tree: cKDTree | None
    triangles: np.ndarray
    grouped: bool
    bvh: object | None


def _point_shape(key: ByContent, with_bvh: bool = True) -> _PointShape:
    given = key.tree
    cloud, (max_points, group_above) = key.kept(), key.extra
    tree = given if given is not None else point_tree(cloud)
    points, slack = cloud, 0.0
    if len(points) > max_points:  # reduce, keeping a certified bound for every original point
        spacing = estimate_radius(cloud, lower=1e-4, upper=1.0, tree=tree) / 0.75  # p90 spacing
        cell = spacing * np.sqrt(len(points) / max_points)  # occupied cells ~ area / cell^2 on surfaces
        while len(points) > max_points:
            points, slack = voxel_representatives(cloud, cell)
            cell *= 1.15
    own_tree = None if points is cloud else point_tree(points)
    cell = None
    if len(points) > group_above:  # cells of about 5 points on a sampled surface
        near = tree if own_tree is None else own_tree
        cell = 2.0 * estimate_radius(points, lower=1e-4, upper=0.005, tree=near) / 0.75
    triangles = point_triangles(points, cell)
    bvh = bvh_of(points, triangles, coal.BVHModelOBB) if with_bvh else None
    return _PointShape(points, slack, own_tree, triangles, cell is not None, bvh)


# a task's clouds: the scene's, less a picked object, with a placed one (a 600k-point BVH holds ~150 MB)
_POINT_SHAPES: Cache[ByContent, _PointShape] = Cache(_point_shape, "cloud BVHs by content", maxsize=4)


def forget_clouds() -> None:
    """Drop what is kept per cloud content (spacings, BVHs): the next call on any cloud builds them afresh, as a new
    process would (benchmarks that plan one cloud several ways time each from scratch)."""
    _SPACINGS.clear()
    _POINT_SHAPES.clear()


class CloudCollision:
    """Exact clearance and validity of one robot against one point cloud (fixed in the world frame).

    Distances start with a k-d tree bound: an object whose enclosing sphere is farther than the cut-off
    from every point needs no narrow phase. Validity starts with one C++ query of the convex hulls."""

    def __init__(
        self,
        robot: Robot,
        cloud: np.ndarray,
        max_points: int = MAX_EXACT_POINTS,
        group_above: int = GROUP_ABOVE,
        cutoff: float = 0.05,
        tree: cKDTree | None = None,
        surface=None,
        points_in_tree: bool = True,
    ):
        """``tree``: a k-d tree over ``cloud`` if the caller has one (building one costs 0.5 s at 1M points).
        ``surface``: a ``planner.world.surface.Surface`` whose triangles join the points in the margin queries
        (``surface_clear``, ``nearest_point``): the surface certificate; the exact point checks stay on the points.
        ``points_in_tree`` False: the margin queries see the surface's triangles alone (the points were certified
        apart)."""
        self.robot = robot
        self.cloud = np.asarray(cloud, dtype=float)
        self.tree = point_tree(self.cloud) if tree is None else tree
        self.cutoff = cutoff  # m: beyond this an object's sphere bound stands in for its exact distance
        self.surface_faces = 0 if surface is None else len(surface)
        key = ByContent(self.cloud, max_points, group_above, tree=self.tree)
        # the points alone: built once per cloud content (``_point_shape``); with a surface the tree holds both
        shape = _point_shape(key, with_bvh=False) if self.surface_faces else _POINT_SHAPES(key)
        points, slack, grouped = shape.points, shape.slack, shape.grouped
        self.points, self.slack = points, slack  # m: distances to ``points`` minus slack bound the cloud's
        self._point_tree = self.tree if points is self.cloud or shape.tree is None else shape.tree
        self._triangles, self._vertices = shape.triangles, points  # (M, 3) indices into ``_vertices``
        if self.surface_faces:  # the surface's triangles after the points' (their corners are cloud points too)
            self._vertices = np.vstack([points, surface.vertices])
            faces = surface.faces + len(points)
            self._triangles = np.vstack([self._triangles, faces]) if points_in_tree else faces
        # a tree hit is a point within the query's margin
        self.exact_hits = slack == 0.0 and not grouped and not self.surface_faces
        self._shape = shape.bvh if not self.surface_faces else bvh_of(self._vertices, self._triangles, coal.BVHModelOBB)
        self._identity = coal.Transform3s()
        objects = robot.collision_model.geometryObjects
        self._meshes = robot.geometry.obb_trees
        self._hulls = robot.geometry.hulls
        spheres = [_object_sphere(h) for h in self._hulls]
        self._centres = np.array([c for c, _ in spheres])
        self._radii = np.array([r for _, r in spheres])
        frames = [b.frame_id for b in robot.bodies_info]  # an object on a body's own frame: its body index
        self._body_of = [frames.index(g.parentFrame) if g.parentFrame in frames else None for g in objects]
        self._geometry = robot.collision_model
        # C++ fast path of ``valid``: hulls vs cloud, stop at first hit
        self._broadphase = self._pair_model(self._hulls, self._shape)
        self._surfaces = self._pair_model(self._meshes, self._shape)
        self._scratch = PerThread(self._new_scratch)

    def _new_scratch(self) -> _Scratch:
        return _Scratch(
            self.robot.model.createData(),
            pin.GeometryData(self._geometry),
            pin.GeometryData(self._broadphase),
            pin.GeometryData(self._surfaces),
            coal.CollisionRequest(),
        )

    # the calling thread's scratch: a query places the robot and collides, a later step reads the results
    @property
    def _data(self) -> pin.Data:
        return self._scratch.get().data

    @property
    def _geometry_data(self) -> pin.GeometryData:
        return self._scratch.get().geometry_data

    @property
    def _broadphase_data(self) -> pin.GeometryData:
        return self._scratch.get().broadphase_data

    @property
    def _surfaces_data(self) -> pin.GeometryData:
        return self._scratch.get().surfaces_data

    def _pair_model(self, shapes: list, cloud_shape) -> pin.GeometryModel:
        """The robot's objects with the given shapes and the cloud on the world joint, one pair per object,
        distal objects first (they meet the scene first, and a query stops at the first contact)."""
        gm = pin.GeometryModel()
        for geom, shape in zip(self.robot.collision_model.geometryObjects, shapes):
            obj = pin.GeometryObject(geom)
            obj.geometry = shape
            gm.addGeometryObject(obj)
        cloud_id = gm.addGeometryObject(pin.GeometryObject("cloud", 0, pin.SE3.Identity(), cloud_shape))
        for g in reversed(range(len(shapes))):
            gm.addCollisionPair(pin.CollisionPair(g, cloud_id))
        return gm

    def surface_clear(self, q: np.ndarray, margin: float) -> bool:
        """No cloud point within ``margin`` (m, plus slack) of the robot's surfaces at q (exact meshes, C++).
        Not signed: along a path from a free start that is what advancement needs."""
        for request in self._surfaces_data.collisionRequests:
            request.security_margin = margin + self.slack
        model = self.robot.model
        return not pin.computeCollisions(
            model, self._data, self._surfaces, self._surfaces_data, self.robot.pin_q(q), True
        )

    def _place(self, q: np.ndarray, reach: float) -> np.ndarray:
        """Place the robot's objects at q; each object's sphere bound (m, less slack) on its distance to the
        nearest point, exact as a bound up to ``reach`` and capped there (a far k-d query is slow)."""
        pin.framesForwardKinematics(self.robot.model, self._data, self.robot.pin_q(q))
        pin.updateGeometryPlacements(self.robot.model, self._data, self._geometry, self._geometry_data)
        placed = self._geometry_data.oMg
        centres = np.array([M.rotation @ c + M.translation for M, c in zip(placed, self._centres)])
        upper = reach + self._radii.max() + self.slack
        nearest, _ = self._point_tree.query(centres, distance_upper_bound=upper)
        return np.minimum(nearest, upper) - self._radii - self.slack

    def _transform(self, g: int) -> coal.Transform3s:
        M = self._geometry_data.oMg[int(g)]
        return coal.Transform3s(M.rotation, M.translation)

    def nearest_point(self, q: np.ndarray, within: float, tol: float = 1e-4) -> tuple[float, np.ndarray] | None:
        """(d, point (3,)) for a robot at q with some cloud point within ``within`` (m) of its surfaces: d
        (less slack) within ``tol`` below the surface distance of the nearest point, by bisection on margin
        queries, and a cloud point (or representative) within d + tol of the surfaces. None when no point
        lies within ``within``."""
        if self.surface_clear(q, within):
            return None
        low, high = 0.0, within  # some point within high + slack; none within low + slack (unless low == 0)
        point = self._surface_hit()
        while high - low > tol:
            mid = 0.5 * (low + high)
            if self.surface_clear(q, mid):
                low = mid
            else:
                high, point = mid, self._surface_hit()
        return max(low - self.slack, 0.0), point

    def _surface_hit(self) -> np.ndarray:
        """The cloud point the last ``surface_clear`` query found within its margin."""
        for result in self._surfaces_data.collisionResults:
            if result.isCollision():
                return self._vertices[self._triangles[result.getContact(0).b2, 0]].copy()
        raise RuntimeError("no contact recorded by the last surface query")

    def signed_clearance(self, q: np.ndarray) -> float:
        """Signed distance (m) from the robot at q to the nearest cloud point, negative when a point lies
        inside a body: exact (libigl on every original point within ``cutoff`` of a body's bounding sphere)
        below ``cutoff``, a lower bound above it. For isolated configurations: start, goal, a path's start."""
        near = self._candidates(q, self.cutoff)
        exact = float(self.robot.geometry.distance(q, near).min()) if len(near) else np.inf
        if exact < self.cutoff:
            return exact
        return max(min(exact, float(self._place(q, 4.0 * self.cutoff).min())), self.cutoff)  # sphere bounds

    def seed_valid(self, q: np.ndarray) -> bool:
        """For a sampling planner's seed: no representative point touches the robot at q. Exact (``valid``)
        when every tree hit is a point's (the cloud neither reduced nor grouped); else states may touch original
        points by up to ``slack``, or count a grouped triangle's gap as free of the hull: a seed only starts the
        optimiser, the exact check judges the path."""
        if self.exact_hits:
            return self.valid(q)
        if not self._broadphase_hit(q, 0.0):  # representatives only: no slack
            return True
        return not self._contact_confirmed() and self._hits_outside()

    def _broadphase_hit(self, q: np.ndarray, security: float) -> bool:
        """Some convex hull meets a (representative) cloud point within ``security`` m at q (C++, stops at
        the first hit, distal objects first)."""
        scratch = self._scratch.get()
        if scratch.broadphase_security != security:
            for request in scratch.broadphase_data.collisionRequests:
                request.security_margin = security
            scratch.broadphase_security = security
        model = self.robot.model
        return bool(
            pin.computeCollisions(
                model, scratch.data, self._broadphase, scratch.broadphase_data, self.robot.pin_q(q), True
            )
        )

    def _hits_outside(self) -> bool:
        """After a broadphase hit whose point is not inside its body: True when the hit object sits on a
        body's frame, so the point lies in the gap between its hull and mesh (a seed accepts that); an object
        on no body's frame could not be judged by winding number, and counts as a contact."""
        for pair, result in zip(self._broadphase.collisionPairs, self._broadphase_data.collisionResults):
            if result.isCollision():
                return self._body_of[pair.first] is not None
        return False

    def valid(self, q: np.ndarray, margin: float = 0.0) -> bool:
        """No cloud point within ``margin`` (m) of the robot at q, inside it included (exact).

        Broadphase by spheres; then a point within the margin of an object's surface is a contact; a
        convex hull contains its mesh, so hull-vs-cloud collision catches points inside a body, and
        only where a hull is hit does libigl decide exactly."""
        if not self._broadphase_hit(q, margin + self.slack):
            return True  # no hull within margin of a point: the meshes, inside them too, are clear
        if self._contact_confirmed():
            return False
        bound = self._place(q, margin)
        near = np.flatnonzero(bound <= margin)
        if len(near) == 0:
            return True
        request = self._scratch.get().collision_request
        request.security_margin = margin + self.slack
        for g in near:
            result = coal.CollisionResult()
            if coal.collide(self._meshes[g], self._transform(g), self._shape, self._identity, request, result):
                if self.exact_hits or self._triangle_touches(q, result, margin):
                    return False
                break  # a representative or a triangle within margin + slack: only the original points decide
        else:
            hit = [g for g in near if self._meshes[g] is not self._hulls[g] and self._hull_hit(g, request)]
            if not hit:
                return True
            if all(self._body_of[g] is not None for g in hit):  # decide on the hit bodies' points alone
                return all(self._body_clear(g, margin) for g in hit)
        points = self._candidates(q, margin)
        return len(points) == 0 or float(self.robot.geometry.distance(q, points).min()) > margin

    def _contact_confirmed(self) -> bool:
        """After a broadphase hit: the point the hit names lies inside its body (winding number), or the hit
        object is a primitive (its own hull): a contact either way. Hulls hug the Panda's meshes, so this
        settles nearly every hit with one point."""
        for pair, result in zip(self._broadphase.collisionPairs, self._broadphase_data.collisionResults):
            if not result.isCollision():
                continue
            g = pair.first
            hit = dict.fromkeys(self._triangles[result.getContact(0).b2].tolist())  # (i, i, i): one point
            points = self._vertices[list(hit)]  # the hit triangle's real cloud points
            k = self._body_of[g]
            if k is None:  # a primitive object is its own hull: exact, when a hit is a point's
                return self.exact_hits and self._meshes[g] is self._hulls[g]
            pin.updateFramePlacements(self.robot.model, self._data)  # computeCollisions placed joints only
            T = self._body_pose(k)
            inside = (points - T[:3, 3]) @ T[:3, :3]
            return any(winding_number(V, F, p) > 0.5 for p in inside for V, F in self.robot.geometry.components[k])
        return False

    def _triangle_touches(self, q: np.ndarray, result: coal.CollisionResult, margin: float) -> bool:
        """After a mesh hit a grouped or reduced tree: whether one of the hit triangle's own cloud points lies
        within ``margin`` of the robot (libigl, exact). That settles most hits of a colliding state with three
        points instead of every candidate (100k points, uniform configurations: 3.6k -> 19.8k checks/s)."""
        points = self._vertices[np.unique(self._triangles[result.getContact(0).b2])]
        return bool(self.robot.geometry.within(q, points, margin).any())

    def _hull_hit(self, g: int, request: coal.CollisionRequest) -> bool:
        """Object g's convex hull (a superset of its mesh) meets the cloud within the request's margin."""
        result = coal.CollisionResult()
        return bool(coal.collide(self._hulls[g], self._transform(g), self._shape, self._identity, request, result))

    def _body_clear(self, g: int, margin: float) -> bool:
        """The cloud points within reach of object g are all farther than ``margin`` from its body (libigl)."""
        M = self._geometry_data.oMg[int(g)]
        centre = M.rotation @ self._centres[g] + M.translation
        points = self.cloud[self.tree.query_ball_point(centre, self._radii[g] + margin)]
        if len(points) == 0:
            return True
        k = self._body_of[g]
        T = self._body_pose(k)
        return float(self.robot.geometry.body_distance(k, (points - T[:3, 3]) @ T[:3, :3]).min()) > margin

    def _body_pose(self, k: int) -> np.ndarray:
        """(4, 4) world-from-body k at the configuration last placed."""
        return self._data.oMf[self.robot.bodies_info[k].frame_id].homogeneous

    def _candidates(self, q: np.ndarray, margin: float) -> np.ndarray:
        """Cloud points within ``margin`` of some body's bounding sphere at q."""
        return self.cloud[near_bodies(self.robot, q, self.cloud, margin, self.tree)]

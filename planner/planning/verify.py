"""The judge: a path is accepted only if the exact geometry certifies every configuration along it.

Obstacle clearance is certified continuously by conservative advancement: at a configuration
with exact clearance c, no point of the robot can reach an obstacle before some body point moves
by c, and a joint step dq moves no body point by more than sum_j lever_j |dq_j| (lever_j bounds the
distance from joint j to any point downstream of it). Self-collision is certified the same way, on the
distance between the SRDF-filtered self pairs (``ExactGeometry.self_clearance``): two bodies of one chain move
relative to each other by at most the motion of the joints between them. Joint limits hold at every waypoint.

Against a point cloud the certificate has a radius r (DESIGN §7, ``planner.world.cloud``): every robot point
stays at least rho from every cloud point, where rho = r along the path and, near an endpoint that sits
closer than r (plus the margin a curve check adds, and 1 mm), rho ramps up from half that endpoint's own exact
clearance at ``ramp`` metres per radian of joint-space arc length away from it. rho changes at most
``ramp`` |dq| per unit of a segment's parameter, so a step of (c - rho) / (L + ramp |dq|) keeps the cloud at
least rho away (L the segment's motion bound).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np

from ..robot.arm import Robot
from ..robot.geometry import lever_arms
from ..world.cloud import CloudCollision
from ..world.collision import SceneCollision
from ..world.obstacle import Obstacle
from ..world.surface import (
    PixelIndex,
    Surface,
    SurfaceSettings,
    cloud_surface,
    drop_crossing,
    edge_for_radius,
    merge_surfaces,
    near_path,
)

SURFACES_KEPT = 4  # surfaces kept per checker, one per pair of path ends (a solve has one; a pick and place a few)
SURFACE_SAMPLES = 30_000  # the near-path points the surface is triangulated on (more: one per cell, ``cloud_surface``)
CLOSE_ENDPOINT = 0.001  # m beyond r and the curve margin: an endpoint this close is relaxed (``_cloud_ramp``)


@dataclass
class Verification:
    ok: bool
    min_clearance: float  # m, smallest exact obstacle clearance evaluated along the path, both ends included (dense
    # where the path comes close: advancement steps by the clearance itself); with a cloud, its certified bound
    checks: int  # exact clearance evaluations
    self_checks: int  # exact self-collision evaluations
    reason: str = ""
    segment: int | None = None  # first failing segment
    position: float | None = None  # where it fails, in waypoint units (segment + fraction)
    positions: list[float] = field(default_factory=list)  # every failure found (one per segment at most)
    self_collision: bool = False  # some failure is a self-collision
    witnesses: list[tuple[np.ndarray, int]] = field(default_factory=list)  # (obstacle point, obstacle index)
    # nearest the robot where a failure came too close to a primitive obstacle
    cloud_witnesses: list[np.ndarray] = field(default_factory=list)  # cloud points nearest a cloud failure
    cloud_clearance: float = np.inf  # m, smallest certified lower bound on the distance to the cloud
    cloud_radius: float = 0.0  # m, r of the certificate (rho along the path, relaxed near close endpoints)
    surface_edge: float = 0.0  # m, h of the surface certificate's triangles (0: the points alone were certified)
    surface_faces: int = 0  # triangles of the sensed surface near the path the certificate checked
    surface_span: float = 0.0  # the share of the path (in segment units) the surface pass had to look at
    surface_failure: bool = False  # the points certified the path, the sensed surface did not
    surface_source: str = ""  # the triangles the surface pass checked: "grid" (the depth views' pixel grid),
    # "estimated" (fans over the points), "grid+estimated" (views and other points); "" where it built none
    surface_patches: list[np.ndarray] = field(default_factory=list)  # samples of the triangles near each surface
    # failure (corners, edge midpoints, centroids), for the repair's rows: a closed hole has no cloud points to show


class PathChecker:
    """Exact clearance of a robot against primitive obstacles and/or a point cloud.

    ``cloud_radius`` r: a path is certified when the robot keeps r from every cloud point (see the module
    docstring for endpoints closer than r); ``ramp`` (m/rad): how fast the requirement grows away from them;
    ``cloud_tree``: a ``scipy.spatial.cKDTree`` over the cloud, if the caller built one. ``views``: the
    ``DepthView`` s the cloud's points came from (any subset of their valid pixels, bit for bit): with ``surface``,
    the triangles near a path are their pixel grid's (``grid_surface``), not estimated from the points."""

    def __init__(
        self,
        robot: Robot,
        obstacles: list[Obstacle] | None = None,
        cloud: np.ndarray | None = None,
        cloud_radius: float = 0.0,
        ramp: float = 0.03,
        cloud_tree=None,
        surface: SurfaceSettings | None = None,
        cloud_collision: CloudCollision | None = None,
        views=(),
    ):
        self.robot = robot
        self.obstacles = list(obstacles or [])
        self.cloud = None if cloud is None or len(cloud) == 0 else np.asarray(cloud, dtype=float)
        self.cloud_radius = float(cloud_radius)
        self.ramp = float(ramp)
        self.cloud_step = 0.02  # m: the largest clearance margin beyond rho one cloud check tries to certify
        self.max_checks = 300  # per segment: a path that creeps along the bound is failed, not certified forever
        self.check_self = True  # certify the self pairs too (the surface pass leaves them to the first)
        self.lever = lever_arms(robot)
        self.scene = SceneCollision(robot, self.obstacles)
        self.cloud_collision = cloud_collision
        if self.cloud is not None and cloud_collision is None:
            self.cloud_collision = CloudCollision(robot, self.cloud, cutoff=self.cloud_radius + 0.04, tree=cloud_tree)
        self.surface = surface if self.cloud is not None else None
        self._surfaces: dict[bytes, tuple] = {}  # (ends) -> (near point indices, surface, its checker): the last few
        self._surface_lock = threading.Lock()
        self.views = tuple(views or ())
        self._pixels: PixelIndex | None = None  # the views' pixels by their points, built on the first surface pass
        self.surface_edge = 0.0  # m, h of the surface certificate (0: the point certificate alone)
        self.surface_source = ""  # "grid" (the views' pixel grid; other points' surface estimated) or "estimated"
        if self.surface is not None:
            self.surface_edge = surface.edge if surface.edge is not None else edge_for_radius(self.cloud_radius)
            self.surface_source = "grid" if self.views else "estimated"
            # the point pass tries margins past twice the triangles' reach, h / sqrt 3 (every point of a triangle with
            # edges <= h lies within it of a corner): where it finds them, no triangle can be near the robot
            self.cloud_step = max(self.cloud_step, 2.2 * self.surface_edge / np.sqrt(3.0))

    def clearance(self, q: np.ndarray) -> float:
        """Certified signed clearance (m) at q: exact within 2 cm of contact, a lower bound beyond; inf when
        there is nothing to hit. Against the cloud: the distance to its nearest point (signed: negative
        when a point lies inside the robot)."""
        c = self.scene.clearance(q)
        if self.cloud_collision is not None:
            c = min(c, self.cloud_collision.signed_clearance(q))
        return c

    def clear_by(self, q: np.ndarray, margin: float) -> bool:
        """Nothing within ``margin`` (m) of the robot's surfaces at q: a cheap boolean (a margin query against the
        cloud, no exact distance), for a q known to be free (a point inside the robot is not looked for)."""
        if self.obstacles and self.scene.clearance(q) < margin:
            return False
        return self.cloud_collision is None or self.cloud_collision.surface_clear(q, margin)

    def valid(self, q: np.ndarray, margin: float = 0.0) -> bool:
        """q is free of self-collision and of contact with the obstacles, and no cloud point lies within
        ``margin`` of the robot (exact)."""
        if self.scene.collides(q):
            return False
        return self.cloud_collision is None or self.cloud_collision.valid(q, margin)

    def seed_valid(self, q: np.ndarray) -> bool:
        """``valid`` for a sampling planner's seed: the same, except that a cloud reduced to voxel
        representatives is checked against those alone (see ``CloudCollision.seed_valid``)."""
        if self.scene.collides(q):
            return False
        return self.cloud_collision is None or self.cloud_collision.seed_valid(q)

    def motion_bound(self, dq: np.ndarray) -> float:
        """Upper bound (m) on how far any body point moves along the straight joint step dq."""
        return float(np.abs(dq) @ self.lever)

    def verify(
        self,
        path: np.ndarray,
        *,
        certify_below: float = 1e-4,
        every_failure: bool = False,
        margin: float = 0.0,
        ends: list[float] | None = None,
    ) -> Verification:
        """Certify the piecewise-linear joint path (M, n); stops at the first uncertifiable point, or with
        ``every_failure`` goes on to the next segment and lists every failing position (for the repair).
        ``margin`` (m): every clearance must exceed it too, so that any curve whose body points stay within
        ``margin`` of the polyline's is certified as well (``planner.planning.timing``). ``ends``: upper bounds on
        the endpoints' cloud clearances (the surface pass keeps the point pass's requirement or less)."""
        robot = self.robot
        path = np.asarray(path, dtype=float)
        out = Verification(True, np.inf, 0, 0, cloud_radius=self.cloud_radius)
        for i, q in enumerate(path):
            if np.any(q < robot.limit_lower - 1e-9) or np.any(q > robot.limit_upper + 1e-9):
                return _fail(out, f"waypoint {i} leaves the joint limits", max(i - 1, 0))
        arc = np.linalg.norm(np.diff(path, axis=0), axis=1)
        ramp = self._cloud_ramp(path, arc, out, certify_below, margin, ends)
        if ramp is None:
            return _fail(out, "the path starts with a cloud point inside the robot", 0, 0.0)
        carry: dict = {"queries": []}  # the last point certified: the next segment starts there; the cloud queries
        for seg, (qa, qb) in enumerate(zip(path[:-1], path[1:])):
            failure = self._self_segment(out, seg, qa, qb, certify_below, carry) if self.check_self else None
            if failure is None:
                failure = self._segment(out, seg, qa, qb, certify_below, ramp, margin, carry)
            if failure is not None:
                _fail(out, *failure)
                queries = carry["queries"]
                carry.clear()  # the failing segment certified nothing for the next one to build on
                carry["queries"] = queries
                if not every_failure:
                    return out
        if len(path) == 1:
            failure = self._self_segment(out, 0, path[0], path[0], certify_below, carry)
            if failure is not None:
                _fail(out, *failure)
        if out.ok and self.obstacles and len(path) > 1 and carry.get("c") is not None:  # the end, exactly
            out.min_clearance = min(out.min_clearance, self.scene.clearance(path[-1]) - margin)
            out.checks += 1
        if out.ok and self.surface_edge > 0 and len(path) > 1:
            self._surface_verify(path, out, certify_below, every_failure, margin, carry["queries"], ramp.ends)
        return out

    def _surface_judge(self, path: np.ndarray, pieces: list[np.ndarray], margin: float, certify_below: float):
        """(the sensed surface near the path, a checker of its triangles or None when there are none, which surface
        it is): built from the cloud points near the path, less the triangles the robot meets at its ends, and kept
        for later paths between the same ends whose points it already holds (a solve checks several: polyline,
        curve, repairs). The points that are pixels of the views get their grid's triangles, the others fans."""
        h, r = self.surface_edge, self.cloud_radius
        reach = r + margin + self.cloud_step + h  # a triangle within r + margin + step: corners within + h
        tree = self.cloud_collision.tree
        near = near_path(self.robot, pieces, self.cloud, tree, reach, 0.5 * h, self.lever)
        key = path[0].tobytes() + path[-1].tobytes()
        with self._surface_lock:
            kept = self._surfaces.get(key)
            if kept is not None and np.isin(near, kept[0], assume_unique=True).all():
                return kept[1], kept[2], kept[3]
            if kept is not None:  # grow it: the next path of this solve is likely near both
                near = np.union1d(near, kept[0])
        settings = self.surface
        points, parts, source = self.cloud[near], [], "estimated"
        if self.views:
            grid, rest = self._pixel_index().grid_surface(points, h, radius=r)
            parts.append(grid)
            source = "grid" if not rest.any() else "grid+estimated" if not rest.all() else "estimated"
            points = points[rest]  # the points no view holds: their surface is estimated
        if len(points):
            parts.append(
                cloud_surface(
                    points,
                    h,
                    radius=r,
                    k=settings.neighbours,
                    max_tilt=np.radians(settings.max_tilt),
                    limit=SURFACE_SAMPLES,
                )
            )
        surface = merge_surfaces(parts, h)
        surface = drop_crossing(surface, self.robot, (path[0], path[-1]), margin=2.0 * certify_below)
        judge = None
        if len(surface):
            used = np.unique(surface.faces)  # the triangles' corners: the points were certified by the first pass
            corners = Surface(surface.vertices[used], np.searchsorted(used, surface.faces), surface.edge)
            collision = CloudCollision(
                self.robot, corners.vertices, cutoff=r + 0.04, surface=corners, points_in_tree=False
            )
            judge = PathChecker(
                self.robot, None, corners.vertices, cloud_radius=r, ramp=self.ramp, cloud_collision=collision
            )
            judge.check_self = False  # the first pass certified the self pairs
        with self._surface_lock:
            self._surfaces[key] = (near, surface, judge, source)
            while len(self._surfaces) > SURFACES_KEPT:
                self._surfaces.pop(next(iter(self._surfaces)))
        return surface, judge, source

    def _pixel_index(self) -> PixelIndex:
        """The views' pixels by their points, made once (one sort of every valid pixel) and shared by the threads."""
        with self._surface_lock:
            if self._pixels is None:
                self._pixels = PixelIndex(self.views)
            return self._pixels

    def _surface_verify(
        self, path: np.ndarray, out: Verification, certify_below: float, every_failure, margin, queries, ends
    ):
        """The surface certificate of a path the points certified: the same advancement, rho and ramp against the
        cloud points near the path and the triangles of their estimated surface (``planner.world.surface``), less
        the triangles the robot crosses at the path's ends. A failure fails ``out``, named as the surface's."""
        h = self.surface_edge
        out.surface_edge = h
        spans = close_spans(queries, len(path) - 1, h / np.sqrt(3.0) + certify_below)
        if not spans:  # the point pass showed every point h / sqrt 3 past its requirement: no triangle is nearer
            return
        out.surface_span = float(sum(b - a for _, a, b in spans) / (len(path) - 1))
        pieces = [np.array([_path_at(path, seg, a), _path_at(path, seg, b)]) for seg, a, b in spans]
        surface, judge, source = self._surface_judge(path, pieces, margin, certify_below)
        out.surface_faces, out.surface_edge, out.surface_source = len(surface), surface.edge, source
        if judge is None:
            return
        check = judge.verify(path, certify_below=certify_below, every_failure=every_failure, margin=margin, ends=ends)
        out.checks += check.checks
        out.cloud_clearance = min(out.cloud_clearance, check.cloud_clearance)
        out.min_clearance = min(out.min_clearance, check.min_clearance)
        if not check.ok:
            out.cloud_witnesses.extend(check.cloud_witnesses)
            for position in check.positions or [check.position]:
                named = {"grid": "pixel grid, ", "grid+estimated": "pixel grid and estimated, "}.get(source, "")
                _fail(out, f"sensed surface ({named}h {h * 1e3:.0f} mm): {check.reason}", check.segment or 0, position)
            out.surface_failure = True
            out.surface_patches.extend(_patches(surface, check.cloud_witnesses))

    def _self_segment(self, out: Verification, seg: int, qa, qb, certify_below: float, carry: dict):
        """(reason, segment, position) where the self pairs come within ``certify_below`` on qa -> qb, or None.

        Conservative advancement on ``ExactGeometry.self_clearance``: two bodies of one chain move relative to
        each other only by the joints between them, at most ``motion_bound`` of the step, so a distance d at s
        certifies the path up to s + d / L; the whole segment is certified, not samples of it. ``carry``: the
        bound certified at this segment's start by the previous one."""
        geometry = self.robot.geometry
        dq = qb - qa
        L = self.motion_bound(dq)
        s, checks = 0.0, 0
        while True:
            q = qa + s * dq
            reuse = s == 0.0 and carry.get("self_q") is not None and np.array_equal(carry["self_q"], q)
            d = carry["self_d"] if reuse else geometry.self_clearance(q)
            out.self_checks += 0 if reuse else 1
            if d < certify_below:
                out.self_collision = True
                why = "self-collision"
                if d > 0:
                    why += f": pairs {d * 1e3:.3f} mm apart, too close to certify"
                return f"{why} on segment {seg} at s={s:.3f}", seg, seg + s
            rest = 1.0 - s
            if d - L * rest >= certify_below:  # the rest of the segment inside what q certified
                carry.update(self_q=qb.copy(), self_d=d - L * rest)
                return None
            checks += 1
            if checks > self.max_checks:
                return f"self clearance too close to certify segment {seg} (at s={s:.3f})", seg, seg + s
            s = min(1.0, s + d / L)

    def _cloud_ramp(
        self,
        path: np.ndarray,
        arc: np.ndarray,
        out: Verification,
        certify_below: float,
        margin: float = 0.0,
        cap: list[float] | None = None,
    ):
        """rho(seg, s): the clearance the cloud must keep at s on segment seg; None when the path starts with
        a cloud point inside the robot (advancement needs a start free of them, it tracks surfaces only)."""
        r = self.cloud_radius
        if self.cloud_collision is None:
            return _Ramp(lambda seg, s: 0.0, [])
        ends = [self.cloud_collision.signed_clearance(path[0]), self.cloud_collision.signed_clearance(path[-1])]
        if cap is not None:
            ends = [min(e, c) for e, c in zip(ends, cap)]
        out.checks += 2
        close = r + margin + CLOSE_ENDPOINT
        if self.cloud_collision.surface_faces:  # the triangles count too (unsigned: the points gave the sign)
            for k, q in enumerate((path[0], path[-1])):
                found = self.cloud_collision.nearest_point(q, close + certify_below)
                ends[k] = ends[k] if found is None else min(ends[k], found[0])
        if ends[0] <= 0:
            return None
        # an endpoint that cannot keep r plus the curve's margin, and the grouped tree's up-to-a-cell caution
        # (``CloudCollision``), starts at half its own clearance: the lift of a held can beside its board began at
        # 6.2 mm from the cloud with r = 5.8 mm and could never certify its first step
        rho0 = [min(r, 0.5 * c) if c < close + certify_below else r for c in ends]
        before = np.concatenate([[0.0], np.cumsum(arc)])  # joint-space arc length from the start, rad
        total = before[-1]

        def rho(seg: int, s: float) -> float:
            b = before[seg] + s * arc[seg] if len(arc) else 0.0
            return min(r, rho0[0] + self.ramp * b, rho0[1] + self.ramp * (total - b))

        return _Ramp(rho, ends)

    def _segment(
        self,
        out: Verification,
        seg: int,
        qa,
        qb,
        certify_below: float,
        rho,
        extra,
        carry: dict,
    ):
        """(reason, segment, position) of the first obstacle or cloud failure on the segment qa -> qb, or None.
        ``carry``: what the previous segment certified at its end (this one's start), reused, not checked again."""
        dq = qb - qa
        L = self.motion_bound(dq)
        if not (self.obstacles or self.cloud is not None):
            return None
        cloud = self.cloud_collision
        s, checks, margin = 0.0, 0, self.cloud_step
        while True:
            q = qa + s * dq
            reuse = s == 0.0 and carry.get("q") is not None and np.array_equal(carry["q"], q)  # a lower bound
            c = carry["c"] if reuse else self.scene.clearance(q) - extra  # primitives: certified above certify_below
            out.checks += 0 if reuse else 1
            if not reuse:  # an exact value (a carried bound only decays: it is not the path's clearance)
                out.min_clearance = min(out.min_clearance, c)  # what a curve within ``extra`` of it keeps
            if c < certify_below:
                why = "collision" if c <= 0 else f"clearance {c * 1e3:.3f} mm too small to certify"
                if self.obstacles:
                    out.witnesses.append(self.scene.witness(q))
                return f"{why} on segment {seg} at s={s:.3f}", seg, seg + s
            step = c / L if L > 0 else np.inf
            if cloud is not None:
                rho_here = rho(seg, s)
                need = rho_here + extra
                if reuse and carry["cloud"] - need >= certify_below:  # no point within carry["cloud"] of it
                    margin = min(self.cloud_step, carry["cloud"] - need)
                # the largest margin m (halving from ``cloud_step``) with no cloud point within need + m of the
                # surfaces: boolean queries with a margin cost a fraction of an exact distance (measured 10x)
                while margin >= certify_below and not (
                    (reuse and need + margin <= carry["cloud"]) or cloud.surface_clear(q, need + margin)
                ):
                    margin *= 0.5
                    out.checks += 1
                if margin < certify_below:
                    found = cloud.nearest_point(q, need + 2.0 * margin)  # that margin's query found a point
                    if found is None:  # not again (an empty query band): no certificate, a failure all the same
                        found = cloud.nearest_point(q, need + self.cloud_step) or (need, q[:0])
                    d, witness = found
                    out.cloud_clearance = min(out.cloud_clearance, d)
                    if len(witness):
                        out.cloud_witnesses.append(witness)
                    return (
                        f"cloud {d * 1e3:.2f} mm from the robot, certificate needs {need * 1e3:.2f} mm, "
                        f"on segment {seg} at s={s:.3f}",
                        seg,
                        seg + s,
                    )
                out.cloud_clearance = min(out.cloud_clearance, rho_here + margin)
                out.min_clearance = min(out.min_clearance, rho_here + margin)
                certified_cloud = need + margin
                growth = self.ramp * float(np.linalg.norm(dq)) if rho_here < self.cloud_radius else 0.0  # rho <= r
                # no point within need + margin at s: the surface pass needs only where margin falls short of h / sqrt 3
                carry["queries"].append((seg, s, margin, L + self.ramp * float(np.linalg.norm(dq))))
                step = min(step, margin / (L + growth) if L > 0 else np.inf)
            if L > 0.0 and s < 1.0:  # the rest of the segment inside what q certified: carry it, check no more
                rest = 1.0 - s  # body motion to its end <= L rest; clearance is 1-Lipschitz in body motion
                c_end = c - L * rest
                cloud_ok = cloud is None or (certified_cloud - need) - (L + growth) * rest >= certify_below
                if c_end >= certify_below and cloud_ok:
                    end_cloud = certified_cloud - L * rest if cloud is not None else np.inf
                    carry.update(q=qb.copy(), c=c_end, cloud=end_cloud)
                    return None
            if cloud is not None:
                margin = min(self.cloud_step, 2.0 * margin)
            if s >= 1.0 or L == 0.0:
                carry.update(q=q, c=c, cloud=certified_cloud if cloud is not None else np.inf)
                return None
            checks += 1
            if cloud is not None and checks > self.max_checks:
                return f"clearance too close to the certificate to finish segment {seg} (at s={s:.3f})", seg, seg + s
            s = min(1.0, s + step)


def _path_at(path: np.ndarray, seg: int, s: float) -> np.ndarray:
    """The configuration at s on segment seg of the polyline."""
    return path[seg] + s * (path[seg + 1] - path[seg])


@dataclass
class _Ramp:
    """rho(seg, s) of a path, and the endpoints' cloud clearances it was built from."""

    rho: object
    ends: list[float]

    def __call__(self, seg: int, s: float) -> float:
        return self.rho(seg, s)


def close_spans(queries: list[tuple], segments: int, reach: float) -> list[tuple[int, float, float]]:
    """(segment, s0, s1): where the point pass's cloud queries do not show every cloud point at least ``reach`` (m)
    beyond its requirement. A query at s with margin m (no point within need + m) and bound K (m of body motion and
    of requirement growth per unit s) shows it over |s' - s| <= (m - reach) / K; everywhere else is close."""
    far: dict[int, list[tuple[float, float]]] = {}
    for seg, s, m, K in queries:
        if m > reach:
            half = (m - reach) / K if K > 0 else np.inf
            far.setdefault(seg, []).append((s - half, s + half))
    spans = []
    for seg in range(segments):
        start = 0.0
        for a, b in sorted(far.get(seg, [])):
            if a > start:
                spans.append((seg, start, min(a, 1.0)))
            start = max(start, b)
            if start >= 1.0:
                break
        if start < 1.0:
            spans.append((seg, start, 1.0))
    return [(seg, a, b) for seg, a, b in spans if b > a]


def _patches(surface: Surface, witnesses: list[np.ndarray], radius: float = 0.03) -> list[np.ndarray]:
    """Samples of the surface's triangles with a corner within ``radius`` of each witness (the optimiser's rows see
    points, and a closed hole has none)."""
    T = surface.triangles()
    samples = np.concatenate([T.reshape(-1, 3), 0.5 * (T + np.roll(T, 1, axis=1)).reshape(-1, 3), T.mean(axis=1)])
    owner = np.concatenate([np.repeat(np.arange(len(T)), 3), np.repeat(np.arange(len(T)), 3), np.arange(len(T))])
    out = []
    for w in witnesses:
        near = np.flatnonzero((np.linalg.norm(T - w, axis=2) <= radius).any(axis=1))
        out.append(samples[np.isin(owner, near)])
    return out


def _fail(out: Verification, reason: str, segment: int, position: float | None = None) -> Verification:
    """Record a failure; the first one names the reason, segment and position."""
    if out.ok:
        out.ok, out.reason, out.segment, out.position = False, reason, segment, position
    if position is not None:
        out.positions.append(position)
    return out

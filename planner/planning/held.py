"""The trajectory optimiser's view of held objects: exact signed distances, no network.

A held object a (``planner.Attached``) is body K + a of the holding robot (``planner.robot.held``). Two kinds of
rows keep it clear (``planner.planning.rows`` evaluates them with the learned bodies' rows):
- against the world's points: the object's own signed distance at each point (analytic for a primitive, libigl
  for a mesh), chained through its link's FK (``point_jacobian`` with the link's joints);
- against the arm: the learned distance of each body it may not touch at samples of the object's surface; the
  sample moves with the object and the distance with the body, so the chain rule takes the joints that move
  the body but not the object, minus those that move the object but not the body (``moves``).
"""

from __future__ import annotations

import itertools

import numpy as np

from .rows import body_networks


class HeldBodies:
    """The held objects of ``kin`` (a holding robot) for a learned ``model`` of the robot without them."""

    def __init__(self, model, kin, samples: int = 160):
        self.model, self.kin = model, kin
        self.K = model.robot.K
        self.items = list(kin.held)
        self.A = len(self.items)
        ancestors = model.ancestors.astype(np.float64)  # (K, n)
        link_index = [model.robot.bodies.index(_link(kin, a)) for a in range(self.A)]
        self.moves = np.array([ancestors[k] for k in link_index])  # (A, n): joints that move object a
        self.spheres = [kin.bodies_info[self.K + a].bounding_sphere for a in range(self.A)]
        self.samples = [item.surface_samples(samples) for item in self.items]
        allowed = dict(kin.held_geometries)
        base = kin.unheld.collision_model.ngeoms
        self.targets = [  # per object: the learned bodies it is kept from
            [k for k, name in enumerate(model.robot.bodies) if name not in allowed[base + a]] for a in range(self.A)
        ]
        self.nets = body_networks(model)

    def code(self, a: int, k: int) -> int:
        """The row key of object a's samples against learned body k (after the K bodies and A objects)."""
        return self.K + self.A + a * self.K + k

    def split(self, code: int) -> tuple[int, int]:
        """(object, learned body) of a ``code``."""
        return divmod(code - self.K - self.A, self.K)

    def distance(self, a: int, p_object: np.ndarray, grad: bool = True):
        return self.items[a].signed_distance(p_object, grad)

    def near_cloud(self, poses: np.ndarray, P: np.ndarray, cutoff: float, tree):
        """(location, body K + a, point, distance) of the points within ``cutoff`` of each object's bounding
        sphere, for poses (L, K + A, 4, 4) of the holding robot (``BodyNetworks.near_pairs`` for objects)."""
        out = [np.zeros(0, int), np.zeros(0, int), np.zeros(0, int), np.zeros(0)]
        if tree is None or len(P) == 0:
            return out
        L = len(poses)
        for a in range(self.A):
            c, r = self.spheres[a]
            T = poses[:, self.K + a]
            centres = np.einsum("lij,j->li", T[:, :3, :3], c) + T[:, :3, 3]
            hits = tree.query_ball_point(centres, r + cutoff, return_sorted=False)
            counts = np.fromiter(map(len, hits), dtype=np.intp, count=L)
            if counts.sum() == 0:
                continue
            loc = np.repeat(np.arange(L), counts)
            point = np.fromiter(itertools.chain.from_iterable(hits), dtype=np.intp, count=int(counts.sum()))
            p_obj = np.einsum("mji,mj->mi", T[loc, :3, :3], P[point] - T[loc, :3, 3])
            d = self.distance(a, p_obj, grad=False)[0]
            for i, v in enumerate((loc, np.full(len(loc), self.K + a), point, d)):
                out[i] = np.concatenate([out[i], v])
        return out

    def near_self(self, poses: np.ndarray, cutoff: float):
        """(location, code, sample, distance): object samples within ``cutoff`` of a body they may not touch
        (learned distance), for bodies whose bounding sphere comes within ``cutoff`` of the object's."""
        out = [[], [], [], []]
        for a in range(self.A):
            c, r = self.spheres[a]
            T = poses[:, self.K + a]
            centre = np.einsum("lij,j->li", T[:, :3, :3], c) + T[:, :3, 3]
            S = self.samples[a]
            world = np.einsum("lij,mj->lmi", T[:, :3, :3], S) + T[:, None, :3, 3]  # (L, m, 3)
            for k in self.targets[a]:
                Tk = poses[:, k]
                ck = np.einsum("lij,j->li", Tk[:, :3, :3], self.nets.centre[k]) + Tk[:, :3, 3]
                near = np.flatnonzero(np.linalg.norm(centre - ck, axis=1) < r + self.nets.radius[k] + cutoff)
                if not len(near):
                    continue
                p_body = np.einsum("lji,lmj->lmi", Tk[near, :3, :3], world[near] - Tk[near, None, :3, 3])
                d = self.nets.distance(k, p_body.reshape(-1, 3)).reshape(len(near), -1)
                loc, sample = np.nonzero(d < cutoff)
                out[0].append(near[loc])
                out[1].append(np.full(len(loc), self.code(a, k)))
                out[2].append(sample)
                out[3].append(d[loc, sample])
        if not out[0]:
            return [np.zeros(0, int), np.zeros(0, int), np.zeros(0, int), np.zeros(0)]
        return [np.concatenate(v) for v in out]

    def min_distance(self, q: np.ndarray, cloud: np.ndarray, tree) -> float:
        """The smallest distance of any object to the cloud or to a body it may not touch, at q (learned/exact)."""
        poses = self.kin.batch_kinematics(np.asarray(q, float)[None])[0]
        big = 1.0
        d_cloud = self.near_cloud(poses, cloud, big, tree)[3]
        d_self = self.near_self(poses, big)[3]
        return float(min(d_cloud.min(initial=np.inf), d_self.min(initial=np.inf)))


def _link(kin, a: int) -> str:
    """The learned body that holds object a."""
    from ..robot.held import holding_link

    return holding_link(kin.unheld, kin.held[a].link)

"""The FKs (CasADi, batched torch, batched NumPy) against Pinocchio's own FK, float64, for two different arms."""

import numpy as np
import pinocchio as pin
import pytest
import torch


def pinocchio_poses(robot, q):
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, q)
    pin.updateFramePlacements(robot.model, data)
    return np.array([data.oMf[b.frame_id].homogeneous for b in robot.bodies_info])


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_fk_matches_pinocchio(name, rng, request):
    robot = request.getfixturevalue(name)
    Q = robot.random_configurations(50, rng)
    expected = np.array([pinocchio_poses(robot, q) for q in Q])
    torch_poses = robot.fk_torch(torch.as_tensor(Q, dtype=torch.float64)).numpy()
    fk = robot.fk_casadi
    casadi_poses = np.array([[np.array(T) for T in fk(q)] for q in Q])
    numpy_poses, axes, origins = robot.batch_kinematics(Q)
    for got in (torch_poses, casadi_poses, numpy_poses, np.array([robot.body_poses(q) for q in Q])):
        assert got.shape == (50, robot.K, 4, 4)
        assert np.abs(got[..., :3, 3] - expected[..., :3, 3]).max() < 1e-10
        assert np.abs(got[..., :3, :3] - expected[..., :3, :3]).max() < 1e-10
    data = robot.model.createData()
    for q, a, o in zip(Q, axes, origins):  # joint axes and origins in the world, as the Jacobian rows use them
        pin.forwardKinematics(robot.model, data, q)
        for j in range(robot.n):
            M = data.oMi[j + 1]
            assert np.allclose(o[j], M.translation, atol=1e-10)
            assert np.allclose(a[j], M.rotation @ robot.chain.axes[j], atol=1e-10)


def test_panda_layout(panda):
    assert panda.n == 7 and panda.K == 9
    assert panda.bodies[0] == "panda_link0" and panda.bodies[-1] == "panda_hand"
    assert panda.lower.shape == panda.upper.shape == panda.velocity_limits.shape == (7,)
    assert panda.tool_frame == "panda_hand_tcp"
    # link0 is fixed to the world: its pose never depends on q
    a, b = panda.body_poses(panda.lower), panda.body_poses(panda.upper)
    assert np.allclose(a[0], b[0]) and not np.allclose(a[1], b[1])
    # the hand body carries the hand mesh plus 4 boxes per finger at the 0.04 m opening
    assert len(panda.bodies_info[-1].meshes) == 9
    assert all(m.is_watertight for b in panda.bodies_info for m in b.meshes)


def test_fk_casadi_is_named_function(panda):
    fk = panda.fk_casadi
    assert fk.name() == "fk" and fk.n_in() == 1 and fk.n_out() == panda.K
    assert fk.size_in(0) == (7, 1) and fk.size_out(0) == (4, 4)


def test_torch_fk_float32_and_batch(panda, rng):
    Q = panda.random_configurations(8, rng)
    p32 = panda.fk_torch(torch.as_tensor(Q, dtype=torch.float32))
    p64 = panda.fk_torch(torch.as_tensor(Q))
    assert p32.dtype == torch.float32
    assert torch.allclose(p32.double(), p64, atol=1e-5)


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_joint_axes_and_origins_match_pinocchio(name, rng, request):
    robot = request.getfixturevalue(name)
    f = robot.joints_casadi
    for q in robot.random_configurations(5, rng):
        axes, origins = (np.array(a) for a in f(q))
        pin.forwardKinematics(robot.model, robot.data, q)
        for j in range(robot.n):
            M = robot.data.oMi[j + 1]
            assert np.allclose(origins[:, j], M.translation, atol=1e-10)
            assert np.allclose(axes[:, j], M.rotation @ robot.chain.axes[j], atol=1e-10)


def test_collision_parts_are_the_meshes_trimesh_loads(panda):
    """``Body.parts`` (coal's triangles, read without trimesh) hold the same vertices and oriented triangles as
    trimesh's ``load(process=True)`` of each collision mesh file, and boxes the same corners and volume."""
    import trimesh

    from planner.robot.arm import object_part

    def oriented(V, F):  # each triangle as its corners, rotated to start at the smallest: order-free, sign-kept
        T = np.round(V[F], 9)
        keys = [tuple(map(tuple, t)) for t in T]
        return {min(k[i:] + k[:i] for i in range(3)) for k in keys}

    for geom in panda.collision_model.geometryObjects:
        V, F = object_part(geom)
        if geom.meshPath and geom.meshPath.lower().endswith(".stl"):
            mesh = trimesh.load(geom.meshPath, force="mesh", process=True)
            assert np.array_equal(np.sort(V, axis=0), np.sort(np.asarray(mesh.vertices), axis=0))
            assert oriented(V, F) == oriented(np.asarray(mesh.vertices), np.asarray(mesh.faces))
        else:
            box = trimesh.creation.box(extents=2 * np.asarray(geom.geometry.halfSide))
            assert np.array_equal(np.unique(V, axis=0), np.unique(box.vertices, axis=0))
            assert trimesh.Trimesh(V, F).volume == pytest.approx(box.volume, rel=1e-12)

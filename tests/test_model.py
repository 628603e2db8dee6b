"""The learned distance: torch fast path vs CasADi twin vs finite differences, batching, cutoff, files."""

import casadi as ca
import numpy as np
import pytest
import torch

import planner
from planner.learned.model import BACKENDS, CollisionModel
from planner.learned.sdf.activations import ACTIVATIONS
from planner.learned.sdf.network import LinkSDF
from planner.learned.sdf.train import body_frames


@pytest.fixture(scope="module", params=[(a, b) for a in ACTIVATIONS for b in BACKENDS], ids=str)
def random_model(request, panda):
    """An untrained network: derivative identities hold for any weights, on either backend."""
    act, backend = request.param
    c, r, s = body_frames(panda)
    net = LinkSDF(c, r, s, act=act, seed=7)
    shipped = planner.load_model("panda")
    return CollisionModel(panda, net, shipped.selfcollision, dtype=torch.float64, cutoff=None, backend=backend)


@pytest.fixture(scope="module")
def shipped():
    return planner.load_model("panda")


def _points(rng, n=60):
    return rng.uniform([-0.6, -0.6, 0.0], [0.6, 0.6, 1.0], size=(n, 3))


def _casadi_jacobian(model, n):
    f = model.casadi(n)
    q, P = f.mx_in(0), f.mx_in(1)
    return f, ca.Function("J", [q, P], [ca.jacobian(f(q, P), q)])


def test_twin_equals_torch_float64(random_model, panda, rng):
    P = _points(rng)
    f, J = _casadi_jacobian(random_model, len(P))
    for q in panda.random_configurations(5, rng):
        d, jac = random_model.distance_and_jacobian(q, P)
        assert np.abs(np.array(f(q, P.T)).ravel() - d).max() < 1e-10
        assert np.abs(np.array(J(q, P.T)) - jac).max() < 1e-9


def test_twin_equals_torch_float32(shipped, panda, rng):
    exact = shipped.to(dtype=torch.float32)
    exact.cutoff = None
    P = _points(rng)
    f = shipped.casadi(len(P))
    for q in panda.random_configurations(5, rng):
        assert np.abs(np.array(f(q, P.T)).ravel() - exact.distance(q, P)).max() < 1e-6


def test_jacobian_matches_finite_differences(random_model, panda, rng):
    P = _points(rng, 40)
    sdf_only = CollisionModel(
        panda, random_model.net, None, dtype=torch.float64, cutoff=None, backend=random_model.backend
    )
    h = 1e-6
    for q in panda.random_configurations(3, rng):
        _, J = sdf_only.distance_and_jacobian(q, P)
        fd = np.stack(
            [(sdf_only.distance(q + h * e, P) - sdf_only.distance(q - h * e, P)) / (2 * h) for e in np.eye(panda.n)],
            axis=1,
        )
        assert np.abs(J - fd).max() < 1e-6
        # the self-collision term adds P'(S) dS/dq to every row; ~20k SVM kernels need a larger FD step
        penalty_grad = random_model.distance_and_jacobian(q, P)[1] - J
        H = 1e-4
        fd_pen = [
            (random_model.self_penalty(q + H * e) - random_model.self_penalty(q - H * e)) / (2 * H)
            for e in np.eye(panda.n)
        ]
        assert np.allclose(penalty_grad, np.array(fd_pen)[None], rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("cutoff", [None, 0.3])
def test_numpy_backend_equals_torch_backend(shipped, panda, rng, cutoff):
    """The CPU NumPy kernel and the torch path (the CUDA path) do the same arithmetic, with and without the cutoff."""
    numpy_m = shipped.to(dtype=torch.float64, backend="numpy")
    torch_m = shipped.to(dtype=torch.float64, backend="torch")
    numpy_m.cutoff = torch_m.cutoff = cutoff
    P = rng.uniform([-0.9, -0.9, -0.1], [0.9, 0.9, 1.3], size=(3000, 3))  # > one chunk per body
    for q in panda.random_configurations(3, rng):
        d_np, J_np = numpy_m.distance_and_jacobian(q, P)
        d_t, J_t = torch_m.distance_and_jacobian(q, P)
        assert np.abs(d_np - d_t).max() < 1e-10
        assert np.abs(J_np - J_t).max() < 1e-9
        assert np.abs(numpy_m.distance(q, P) - d_np).max() < 1e-12


def test_backend_choice_is_checked(shipped):
    assert shipped.backend == "numpy"  # the CPU default
    with pytest.raises(planner.ModelError, match="backend 'jax' is not available"):
        shipped.to(backend="jax")


def test_batch_equals_loop(shipped, panda, rng):
    P = _points(rng)
    Q = panda.random_configurations(4, rng)
    batch = shipped.distance_batch(Q, P)
    loop = np.stack([shipped.distance(q, P) for q in Q])
    assert batch.shape == (4, len(P)) and np.abs(batch - loop).max() < 1e-5


def test_cutoff_is_exact_below_and_a_bound_above(shipped, panda, rng):
    full = shipped.to()
    full.cutoff = None
    P = rng.uniform([-1, -1, -0.2], [1, 1, 1.4], size=(3000, 3))
    for q in panda.random_configurations(3, rng):
        fast, ref = shipped.sdf(q, P), full.sdf(q, P)
        near = ref < shipped.cutoff - 0.01
        assert np.abs(fast[near] - ref[near]).max() < 1e-6
        assert np.all(fast[~near] >= shipped.cutoff - 0.02)


def test_learned_sdf_close_to_exact(shipped, panda, rng):
    """The shipped model against the exact geometry near the arm (RMSE well under 5 mm)."""
    errs = []
    for q in panda.random_configurations(5, rng):
        poses = panda.body_poses(q)
        P = np.vstack(
            [panda.bodies_info[k].mesh.sample(100) @ poses[k][:3, :3].T + poses[k][:3, 3] for k in range(panda.K)]
        )
        P += rng.normal(size=P.shape) * 0.02
        errs.append(shipped.sdf(q, P) - panda.exact_distance(q, P))
    assert np.sqrt(np.mean(np.concatenate(errs) ** 2)) < 0.005


def test_float64_and_device(shipped, panda, rng):
    P = _points(rng)
    q = panda.random_configurations(1, rng)[0]
    d64 = shipped.to(dtype=torch.float64).distance(q, P)
    assert np.abs(d64 - shipped.distance(q, P)).max() < 1e-5


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu(shipped, panda, rng):
    P = _points(rng)
    q = panda.random_configurations(1, rng)[0]
    gpu = shipped.to(device="cuda")
    assert np.abs(gpu.distance(q, P) - shipped.distance(q, P)).max() < 1e-5
    assert np.abs(gpu.distance_and_jacobian(q, P)[1] - shipped.distance_and_jacobian(q, P)[1]).max() < 1e-4


def test_model_errors(shipped, ur5, tmp_path):
    with pytest.raises(planner.ModelError, match="trained for robot 'panda'"):
        planner.load_model(ur5, folder=planner.resources.models_dir() / "panda")
    with pytest.raises(planner.ModelError, match="no model folder"):
        planner.load_model("panda", folder=tmp_path / "nothing")
    with pytest.raises(planner.InputError, match=r"shape \(7,\)"):
        shipped.distance(np.zeros(3), np.zeros((2, 3)))
    with pytest.raises(planner.InputError, match="NaN"):
        shipped.distance(np.zeros(7), np.full((2, 3), np.nan))


def test_model_files_are_plain_arrays():
    folder = planner.resources.models_dir() / "panda"
    for path in folder.glob("*.npz"):
        with np.load(path, allow_pickle=False) as f:
            assert all(f[k].dtype != object for k in f.files)


def test_analytic_rows_jacobian_matches_casadi_ad(random_model, panda, rng):
    """The trajectory optimiser's analytic row Jacobian (body_rows) equals CasADi's AD of the twin."""
    from planner.learned.symbolic import symbolic_model

    sym = symbolic_model(random_model)
    q = ca.MX.sym("q", panda.n)
    bodies = [(k, _points(rng, 5)) for k in (2, 5, panda.K - 1)]
    d, J = sym.body_rows(q, bodies)
    poses = panda.fk_casadi(q)
    ref = ca.vertcat(*[sym.body_distance(k, poses[k], ca.DM(P.T)).T for k, P in bodies])
    f = ca.Function("f", [q], [d, J, ref, ca.jacobian(ref, q)])
    s, gs = sym.score_and_gradient(q)
    fs = ca.Function("fs", [q], [s, gs, ca.jacobian(sym.score(q), q)])
    for q0 in panda.random_configurations(3, rng):
        d0, J0, r0, Jr = (np.array(v) for v in f(q0))
        assert np.abs(d0 - r0).max() < 1e-12
        assert np.abs(J0 - Jr).max() < 1e-9
        s0, g0, gr = (np.array(v) for v in fs(q0))
        assert np.abs(g0 - gr).max() < 1e-9 * max(1.0, np.abs(gr).max())
        assert abs(s0.item() - float(random_model.selfcollision.score(q0)[0])) < 1e-9


@pytest.mark.parametrize("name", list(ACTIVATIONS))
def test_each_activation_is_one_formula_on_every_backend(name, rng):
    """numpy, torch and casadi evaluate the same value and slope, and the slope is the derivative."""
    act = ACTIVATIONS[name]
    z = np.concatenate([rng.normal(scale=3.0, size=200), [-800.0, -30.0, 0.3, 30.0, 800.0]])
    with np.errstate(over="ignore"):
        a_np, s_np = (np.asarray(v, float) for v in act.value_and_slope(np, z))
    a_t, s_t = (v.double().numpy() for v in act.value_and_slope(torch, torch.as_tensor(z)))
    x = ca.MX.sym("z", len(z))
    a_ca, s_ca = (np.array(ca.Function("f", [x], [v])(z)).ravel() for v in act.value_and_slope(ca, x))
    for a, s in ((a_t, s_t), (a_ca, s_ca)):
        assert np.allclose(a, a_np, rtol=1e-12, atol=1e-12) and np.allclose(s, s_np, rtol=1e-12, atol=1e-12)
    assert np.all(np.isfinite(a_np)) and np.all(np.isfinite(s_np))
    if name != "relu":  # a smooth activation: the slope is its derivative
        h, zz = 1e-6, z[:200]
        fd = (np.asarray(act(np, zz + h)) - np.asarray(act(np, zz - h))) / (2 * h)
        assert np.allclose(fd, s_np[:200], atol=1e-6)
    reference = {"relu": torch.relu, "silu": torch.nn.functional.silu, "softplus": torch.nn.functional.softplus}[name]
    assert np.allclose(a_np[:200], reference(torch.as_tensor(z[:200])).numpy(), atol=1e-12)


@pytest.mark.parametrize("name", [a for a in ACTIVATIONS if a != "relu"])
def test_every_trainable_activation_plans_through_solve(name, panda):
    """A model whose networks use ``name`` (the shipped weights, evaluated with that activation) goes through
    the NumPy backend, the NLP rows and the exact check: the result is exact-verified."""
    shipped = planner.load_model("panda")
    net = LinkSDF.from_arrays(shipped.net.to_arrays(), name)
    model = CollisionModel(panda, net, shipped.selfcollision)
    assert model.backend == "numpy"
    p = planner.load_problems(planner.resources.problems_dir() / "simple.yaml")[0]
    result = planner.solve(p.start, p.goal, robot=model, scene=p.scene)
    assert result.success, result.message
    assert result.info["solves"] >= 1  # the optimiser ran on the rows of that activation

"""The trajectory NLP: NumPy rows against the CasADi twin, the Hessian against CasADi AD, the trust region."""

import casadi as ca
import numpy as np
import pytest

import planner
from planner.planning.trajopt import TrajectoryOptimiser, TrajOptSettings, _location_configs, _smooth_terms


@pytest.fixture(scope="module")
def problem():
    p = planner.load_problems(planner.resources.problems_dir() / "simple.yaml")[1]
    model = planner.load_model("panda")
    cloud = p.scene.pointcloud(800.0, seed=0)
    return p, model, cloud


def _trajectory(p, T, rng):
    Q = np.linspace(p.start, p.goal, T)
    Q[1:-1] += rng.normal(scale=0.05, size=Q[1:-1].shape)
    return Q


def _rows_and_jacobian(prob, x):
    sym = ca.MX.sym("x", len(x))
    J = ca.Function("J", [sym], [ca.jacobian(prob.rows(sym), sym)])
    return np.array(prob.rows(x)).ravel(), np.array(J(x))


@pytest.mark.parametrize("temperature", [None, 0.001], ids=["row-per-point", "soft-minimum"])
def test_numpy_rows_equal_twin_rows(problem, rng, temperature):
    """Same active set, same rows and Jacobian from ``TrajectoryRows`` (NumPy) and the twin's expressions."""
    p, model, cloud = problem
    settings = TrajOptSettings(waypoints=8, margin=0.15, self_band=20.0, temperature=temperature)
    Q = _trajectory(p, settings.waypoints, rng)
    opt = TrajectoryOptimiser(model, p.start, p.goal, cloud, settings)
    active = opt.select(Q)[0]
    assert any(k < 0 for _, k in active) and any(k >= 0 for _, k in active)  # both kinds of row take part
    fast = opt.build(Q, active)
    twin = TrajectoryOptimiser(
        model, p.start, p.goal, cloud, TrajOptSettings(**{**settings.__dict__, "rows": "casadi"})
    )
    slow = twin.build(Q, active)
    assert fast.n_rows == slow.n_rows and np.array_equal(fast.lbg, slow.lbg)
    for x in (fast.x0, fast.x0 + rng.normal(scale=0.02, size=fast.x0.shape)):
        g_fast, J_fast = _rows_and_jacobian(fast, x)
        g_slow, J_slow = _rows_and_jacobian(slow, x)
        assert np.abs(g_fast - g_slow).max() < 1e-6 * max(1.0, np.abs(g_slow).max())
        assert np.abs(J_fast - J_slow).max() < 1e-6 * max(1.0, np.abs(J_slow).max())
    if temperature is not None:  # a soft-minimum row never exceeds its group's closest point
        per_point = TrajOptSettings(**{**settings.__dict__, "temperature": None})
        exact = TrajectoryOptimiser(model, p.start, p.goal, cloud, per_point).build(Q, active)
        g_soft, g_points = (np.array(b.rows(fast.x0)).ravel() for b in (fast, exact))
        assert g_soft.size < g_points.size
        assert g_soft.min() <= g_points.min() + 1e-12


def test_numpy_rows_jacobian_matches_finite_differences(problem, rng):
    p, model, cloud = problem
    settings = TrajOptSettings(waypoints=6, margin=0.1)
    Q = _trajectory(p, settings.waypoints, rng)
    opt = TrajectoryOptimiser(model, p.start, p.goal, cloud, settings)
    prob = opt.build(Q, opt.select(Q)[0])
    _, J = _rows_and_jacobian(prob, prob.x0)
    h = 1e-6
    for j in rng.choice(len(prob.x0), 6, replace=False):
        e = np.zeros_like(prob.x0)
        e[j] = h
        fd = (np.array(prob.rows(prob.x0 + e)).ravel() - np.array(prob.rows(prob.x0 - e)).ravel()) / (2 * h)
        assert np.abs(fd - J[:, j]).max() < 1e-4 * max(1.0, np.abs(fd).max())


def test_smooth_terms_equal_the_path_they_describe(panda, rng):
    """The mapped step functions, placed by constant matrices, give the eq. 10 cost of the whole path
    (``path_cost``), its joint and tool step rows, and a step-row Jacobian equal to central differences."""
    from planner.planning.result import path_cost

    T = 7
    cost, steps, _ = _smooth_terms(panda, T)
    a, b = panda.random_configurations(2, rng)
    x = panda.random_configurations(T - 2, rng).ravel()
    Q = np.vstack([a, x.reshape(T - 2, -1), b])
    assert float(cost(x, a, b)) == pytest.approx(path_cost(panda, Q), rel=1e-12)
    tool = np.array([panda.frame_pose(q)[:3, 3] for q in Q])
    expected = np.ravel(np.column_stack([np.sum(np.diff(Q, axis=0) ** 2, 1), np.sum(np.diff(tool, axis=0) ** 2, 1)]))
    rows, J = steps(x, a, b)
    np.testing.assert_allclose(np.array(rows).ravel(), expected, rtol=1e-10, atol=1e-14)
    J, h = np.array(J), 1e-6
    for j in range(0, len(x), 5):
        e = np.zeros_like(x)
        e[j] = h
        fd = (np.array(steps(x + e, a, b)[0]) - np.array(steps(x - e, a, b)[0])).ravel() / (2 * h)
        np.testing.assert_allclose(J[:, j], fd, atol=1e-6)


def test_gauss_newton_hessian_is_exact_for_linear_residuals(panda, rng):
    """The Gauss-Newton Hessian drops only the residuals' curvature: at zero joint-step weight it is PSD, and
    its joint-step part equals CasADi's exact Hessian of the joint-step rows."""
    T = 5
    _, steps, hess = _smooth_terms(panda, T)
    X = ca.SX.sym("X", panda.n * (T - 2))
    a, b = panda.random_configurations(2, rng)
    lam = np.zeros(2 * (T - 1))
    lam[0::2] = rng.uniform(0.5, 2.0, T - 1)
    exact = ca.Function("H", [X], [ca.hessian(ca.dot(lam, steps(X, a, b)[0]), X)[0]])
    x0 = panda.random_configurations(T - 2, rng).ravel()
    H = np.array(hess(x0, a, b, 0.0, lam))
    assert np.abs(np.triu(np.array(exact(x0))) - H).max() < 1e-9
    lam[1::2] = 1.0
    H = np.array(hess(x0, a, b, 1.0, lam))
    full = np.triu(H) + np.triu(H, 1).T
    assert np.linalg.eigvalsh(full).min() > -1e-9


def test_gauss_newton_hessian_equals_its_definition(panda, rng):
    """The Hessian assembled from per-waypoint Jacobians equals its definition on the whole trajectory:
    2 lam_f Jr^T Jr (Jr: the Jacobian of every step's body-origin differences) + the joint-step rows' exact
    Hessians + 2 lam_ee,t Je_t^T Je_t (Je_t: the tool step's), upper triangle."""
    T, n = 6, panda.n
    _, _, hess = _smooth_terms(panda, T)
    X = ca.SX.sym("X", n * (T - 2))
    a, b = panda.random_configurations(2, rng)
    cols = [ca.DM(a)] + [X[t * n : (t + 1) * n] for t in range(T - 2)] + [ca.DM(b)]
    origins = [ca.vertcat(*[Tk[:3, 3] for Tk in panda.fk_casadi(c)]) for c in cols]
    tool = [panda.tool_fk_casadi(c)[:3, 3] for c in cols]
    lam_f, lam = 0.7, rng.uniform(0.5, 2.0, 2 * (T - 1))
    Jr = ca.jacobian(ca.vertcat(*[origins[t + 1] - origins[t] for t in range(T - 1)]), X)
    H = 2 * lam_f * Jr.T @ Jr
    for t in range(T - 1):
        H += lam[2 * t] * ca.hessian(ca.sumsqr(cols[t + 1] - cols[t]), X)[0]
        Je = ca.jacobian(tool[t + 1] - tool[t], X)
        H += 2 * lam[2 * t + 1] * Je.T @ Je
    x0 = panda.random_configurations(T - 2, rng).ravel()
    expected = np.triu(np.array(ca.Function("H", [X], [H])(x0)))
    assert np.abs(np.array(hess(x0, a, b, lam_f, lam)) - expected).max() < 1e-10


def test_trust_region_keeps_each_round_near_the_current_trajectory(problem):
    """One round with a tiny region moves no joint of any waypoint further than the region allows."""
    p, model, cloud = problem
    settings = TrajOptSettings(waypoints=10, refresh=1, trust_region=0.01)
    Q0 = np.linspace(p.start, p.goal, settings.waypoints)
    result = TrajectoryOptimiser(model, p.start, p.goal, cloud, settings).solve(Q0)
    assert result.rounds == 1
    assert np.abs(result.q - Q0).max() <= 0.01 + 1e-6  # IPOPT may relax a bound by 1e-8 relative


def test_batched_selection_equals_per_location_reference(problem, rng):
    """``select`` (one screening product for all locations) picks what a per-location loop over the
    model's own ``body_distances`` picks, and reports the same shortfall."""
    import torch

    p, model, cloud = problem
    settings = TrajOptSettings(waypoints=8, margin=0.25)
    Q = _trajectory(p, settings.waypoints, rng)
    opt = TrajectoryOptimiser(model, p.start, p.goal, cloud, settings)
    active, worst, _ = opt.select(Q)
    reference = model.to(dtype=torch.float64, backend="torch")
    taus, configs = _location_configs(Q, settings.midpoints)
    eps = opt.eps(taus)
    expected, expected_worst = {}, 0.0
    for i, q in enumerate(configs):
        d = reference.body_distances(q, cloud, opt._cutoff)
        expected_worst = max(expected_worst, float(np.max(eps[i] - d, initial=0.0)))
        for k in range(model.robot.K):
            near = np.flatnonzero(d[k] < eps[i] + settings.margin)
            if near.size:
                expected[(i, k)] = np.sort(near[np.argsort(d[k, near])[: settings.max_points_per_body]])
    picked = {key: np.sort(v) for key, v in active.items() if key[1] >= 0}
    assert picked.keys() == expected.keys() and len(picked) > 3
    assert all(np.array_equal(picked[key], expected[key]) for key in picked)
    assert abs(worst - expected_worst) < 1e-6 or worst >= 1.0  # 1.0: a violated S verdict outside the rows

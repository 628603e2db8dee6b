"""Self-collision SVM: data, analytic gradient, P(s), storage and input checks, on a tiny model built here."""

import json

import numpy as np
import pytest

from planner.errors import InputError, ModelError
from planner.learned.selfcollision import (
    COLLIDING,
    FREE,
    SC_ARRAYS,
    SC_META,
    SelfCollisionModel,
    SelfCollisionSettings,
    evaluate,
    make_dataset,
    normalise,
    train_selfcollision,
)
from planner.resources import models_dir

SETTINGS = SelfCollisionSettings.small(3000, seed=7)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PLANNER_CACHE", str(tmp_path_factory.mktemp("cache")))
        yield


@pytest.fixture(scope="module")
def data(panda, cache):
    return make_dataset(panda, SETTINGS, progress=False)


@pytest.fixture(scope="module")
def model(panda, data):
    return train_selfcollision(panda, SETTINGS, progress=False)


def central_differences(model, q, h=1e-4):
    """(B, n) central finite differences of the score (rad steps; with 10^4 support vectors the score's
    rounding noise, ~1e-11, would dominate steps much below 1e-4)."""
    grad = np.empty_like(q)
    for j in range(q.shape[1]):
        step = np.zeros(q.shape[1])
        step[j] = h
        grad[:, j] = (model.score(q + step) - model.score(q - step)) / (2 * h)
    return grad


def test_dataset_deterministic_and_uniform_held_out(panda, data):
    again = make_dataset(panda, SETTINGS, progress=False)  # from the cache
    assert all(np.array_equal(data[k], again[k]) for k in data)
    assert data["validation_q"].shape == (3000, panda.n) and data["test_q"].shape == (3000, panda.n)
    assert not np.array_equal(data["validation_q"], data["test_q"])
    assert set(np.unique(data["train_y"])) == {FREE, COLLIDING}
    assert data["train_boundary"].sum() == 2 * SETTINGS.boundary
    boundary_q, boundary_y = data["train_q"][data["train_boundary"]], data["train_y"][data["train_boundary"]]
    for q, y in zip(boundary_q[::37], boundary_y[::37]):  # bisected samples keep their exact labels
        assert panda.in_self_collision(q) == (y == COLLIDING)
    half = SETTINGS.boundary  # colliding ends first, then the free ends of the same brackets
    width = np.abs(
        normalise(boundary_q[:half], panda.lower, panda.upper, "symmetric")
        - normalise(boundary_q[half:], panda.lower, panda.upper, "symmetric")
    ).max(1)
    assert np.median(width) < 0.2


def test_gradient_matches_central_differences(panda, model, rng):
    q = panda.random_configurations(6, rng)
    s, grad = model.score_and_gradient(q)
    assert s.shape == (6,) and grad.shape == (6, panda.n)
    np.testing.assert_allclose(s, model.score(q), rtol=1e-12)
    np.testing.assert_allclose(grad, central_differences(model, q), rtol=1e-5, atol=1e-7)


def test_penalty_levels_and_monotone(model):
    lo, hi = model.mu - model.sigma, model.mu + model.sigma
    assert model.penalty(lo) == pytest.approx(-0.95, rel=1e-12)
    assert model.penalty(hi) == pytest.approx(-0.001, rel=1e-9)
    s = np.linspace(lo - 3 * model.sigma, hi + 3 * model.sigma, 2001)
    p = model.penalty(s)
    assert p.shape == s.shape and np.all(np.diff(p) > 0) and np.all((p > -1) & (p < 0))
    wide = model.penalty(np.linspace(lo - 50 * model.sigma, hi + 50 * model.sigma, 2001))
    assert np.all(np.diff(wide) >= 0) and np.all((wide >= -1) & (wide <= 0))  # saturates, never turns back
    assert np.all(model.penalty_derivative(s) > 0)
    assert model.penalty(hi + 10 * model.sigma) > -1e-7  # P -> 0 deep in the free region
    h = 1e-6 * model.sigma
    np.testing.assert_allclose(
        model.penalty_derivative(s), (model.penalty(s + h) - model.penalty(s - h)) / (2 * h), rtol=1e-5, atol=1e-9
    )


def test_score_matches_sklearn(panda, model, data, rng):
    from sklearn.svm import SVC

    hp = model.metadata["hyperparameters"]
    x = normalise(data["train_q"], panda.lower, panda.upper, hp["norm_mode"])
    svc = SVC(kernel="rbf", C=hp["C"], gamma=hp["gamma"], class_weight={COLLIDING: hp["colliding_weight"], FREE: 1.0})
    svc.fit(x, data["train_y"])
    q = panda.random_configurations(200, rng)
    x_test = normalise(q, panda.lower, panda.upper, hp["norm_mode"])
    np.testing.assert_allclose(model.score(q), svc.decision_function(x_test), rtol=1e-8, atol=1e-8)
    assert np.array_equal(svc.predict(x_test) == COLLIDING, model.score(q) < 0)


def test_screen_is_score_in_single_precision(panda, rng):
    """The optimiser's screen of where S rows go stays within 0.01 of the score (its band is 1.0 wide), on the
    shipped SVM (16,880 support vectors, where single-precision sums lose most)."""
    from planner.learned.model import shared_model

    svm = shared_model("panda").selfcollision
    q = panda.random_configurations(300, rng)
    exact, screened = svm.score(q), svm.screen(q)
    assert screened.shape == exact.shape and screened.dtype == np.float64
    assert np.abs(screened - exact).max() < 0.01
    assert np.abs(exact).mean() > 1.0  # the comparison is not between near-zero numbers


def test_save_load_round_trip(panda, model, tmp_path, rng):
    model.save(tmp_path)
    with np.load(tmp_path / SC_ARRAYS, allow_pickle=False) as z:
        assert z["support_vectors"].shape == (len(model.dual_coef), panda.n)
        assert z["norm_mode"].dtype.kind == "U" and z["dual_coef"].dtype == np.float64
    meta = json.loads((tmp_path / SC_META).read_text())
    assert meta["robot"] == "panda" and meta["fingerprint"] == panda.fingerprint
    loaded = SelfCollisionModel.load(tmp_path, panda)
    q = panda.random_configurations(50, rng)
    np.testing.assert_array_equal(loaded.score(q), model.score(q))
    assert (loaded.threshold, loaded.k, loaded.b0) == (model.threshold, model.k, model.b0)


def test_load_for_another_robot_refused(panda, ur5, model, tmp_path):
    model.save(tmp_path)
    with pytest.raises(ModelError, match="panda") as err:
        SelfCollisionModel.load(tmp_path, ur5)
    assert "ur5" in str(err.value) and ur5.fingerprint in str(err.value)


def test_verdict_and_evaluate(panda, model, data):
    q = data["test_q"][:20]
    verdict = model.is_colliding(q)
    assert verdict.shape == (20,) and verdict.dtype == bool
    assert isinstance(model.is_colliding(q[0]), bool)
    assert np.array_equal(verdict, model.score(q) < model.threshold)
    table = evaluate(panda, model, data["test_q"], data["test_y"])
    assert set(table) >= {"verdict", "mu_sigma", "zero"}
    assert 0.5 < table["zero"]["accuracy"] <= 1.0 and table["verdict"]["threshold"] == model.threshold
    acc = model.metadata["accuracy"]
    assert set(acc) == {"train", "validation", "test"} and acc["test"]["zero"] == table["zero"]


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros(6),
        np.zeros((3, 8)),
        np.zeros((2, 3, 7)),
        np.full((2, 7), np.nan),
        np.array([[np.inf] * 7]),
        "q",
        [1] * 6,
    ],
)
def test_bad_shapes_raise_input_error(model, bad):
    with pytest.raises(InputError):
        model.score(bad)
    with pytest.raises(InputError):
        model.score_and_gradient(bad)


def test_bad_labels_raise_input_error(panda, model, data):
    with pytest.raises(InputError):
        evaluate(panda, model, data["test_q"][:5], np.zeros(5))
    with pytest.raises(InputError):
        evaluate(panda, model, data["test_q"][:5], np.ones(4))


def test_shipped_model(panda, rng):
    folder = models_dir() / "panda"
    if not (folder / SC_ARRAYS).is_file():
        pytest.skip("no shipped self-collision model")
    meta = json.loads((folder / SC_META).read_text())
    assert meta["robot"] == "panda" and meta["fingerprint"] == panda.fingerprint
    shipped = SelfCollisionModel.load(folder, panda)
    q = panda.random_configurations(3, rng)
    _, grad = shipped.score_and_gradient(q)
    np.testing.assert_allclose(grad, central_differences(shipped, q), rtol=1e-5, atol=1e-7)

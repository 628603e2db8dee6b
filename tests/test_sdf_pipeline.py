"""The SDF pipeline end to end at tiny scale: data, training, files, evaluation, reconstruction."""

import json

import numpy as np
import pytest

import planner
from planner.learned.sdf.data import SdfDataSettings, generate
from planner.learned.sdf.evaluate import evaluate_sdf
from planner.learned.sdf.pipeline import train_sdf_model
from planner.learned.sdf.reconstruct import reconstruct
from planner.learned.sdf.train import SdfTrainSettings


@pytest.fixture(scope="module")
def tiny(panda, tmp_path_factory):
    folder = tmp_path_factory.mktemp("tiny_model")
    data = SdfDataSettings(points_per_body=3000, chunk=1500, seed=5)
    meta = train_sdf_model(
        panda,
        folder,
        data,
        SdfTrainSettings(max_epochs=3, batch=512, seed=5),
        n_jobs=1,
        progress=False,
        use_cache=False,
    )
    return folder, data, meta


def test_data_deterministic_and_labelled(panda):
    s = SdfDataSettings(points_per_body=1000, chunk=500, seed=3)
    a, b = generate(panda, s, n_jobs=1, progress=False), generate(panda, s, n_jobs=1, progress=False)
    assert np.array_equal(a["points"], b["points"]) and a["points"].shape == (panda.K, 1000, 3)
    k = 4
    assert np.allclose(a["distance"][k], panda.geometry.body_distance(k, a["points"][k].astype(float)), atol=1e-6)
    assert (a["distance"] < 0).any() and (a["distance"] > 1.0).any()


def test_tiny_training_writes_model(tiny, panda):
    folder, _, meta = tiny
    saved = json.loads((folder / "sdf.json").read_text())
    assert saved["robot"] == "panda" and saved["fingerprint"] == panda.fingerprint
    assert saved["architecture"] == {**saved["architecture"], "hidden": 64, "layers": 2, "activation": "relu"}
    assert meta["training"]["epochs"] <= 3
    model = planner.load_model("panda", folder=folder)
    q = np.zeros(7)
    assert model.sdf(q, np.zeros((5, 3))).shape == (5,)


def test_tiny_evaluation_fields(tiny, panda):
    folder, data, _ = tiny
    model = planner.load_model("panda", folder=folder)
    out = evaluate_sdf(panda, model, data, test_points=2000, n_jobs=1, progress=False, configurations=2)
    for key in ("rmse_near_cm", "rmse_far_cm", "wholebody_rmse_near_cm", "wholebody_rmse_far_cm", "per_body"):
        assert key in out
    assert set(out["per_body"]) == set(panda.bodies)
    assert out["test_seed"] != data.seed


def test_reconstruction(tmp_path):
    model = planner.load_model("panda")
    files = reconstruct(model, np.array([0, -0.785, 0, -2.356, 0, 1.571, 0.785]), tmp_path / "r", resolution=0.03)
    assert [f.suffix for f in files] == [".ply", ".ply", ".png"] and all(f.stat().st_size > 1000 for f in files)

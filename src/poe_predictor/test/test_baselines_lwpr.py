"""LWPR (Vijayakumar et al. 2005) on known functions: learns, improves with data, saves/loads, is seeded."""

import numpy as np
import pytest

from poe_predictor.lwpr import LWPR


def smooth_2d(x: np.ndarray) -> np.ndarray:
    return np.sin(2.0 * x[:, 0]) * np.cos(1.5 * x[:, 1]) + 0.5 * x[:, 0] ** 2


def nmse(pred: np.ndarray, truth: np.ndarray) -> float:
    return float(np.mean((pred - truth) ** 2) / np.var(truth))


@pytest.fixture(scope="module")
def data_2d():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (1500, 2))
    y = smooth_2d(x) + rng.normal(0, 0.02, len(x))
    xt = rng.uniform(-1, 1, (500, 2))
    return x, y, xt, smooth_2d(xt)


def test_learns_smooth_2d_function_and_improves_with_data(data_2d):
    x, y, xt, yt = data_2d
    errors = []
    for n in (60, 1500):
        model = LWPR(init_D=50.0, update_D=False, norm_in=1.0, norm_out=1.0, n_passes=3, seed=0).fit(x[:n], y[:n])
        errors.append(nmse(model.predict(xt), yt))
    assert errors[1] < 0.005, errors
    assert errors[1] < 0.2 * errors[0], errors
    assert model.predict(xt).shape == (500,)  # 1-D target -> 1-D prediction


def test_local_linear_models_fit_a_linear_function_almost_exactly():
    rng = np.random.default_rng(1)
    x = rng.uniform(-1, 1, (400, 3))
    coef = np.array([2.0, -3.0, 0.5])
    model = LWPR(init_D=4.0, update_D=False, norm_in=1.0, norm_out=1.0, init_projections=3, n_passes=3)
    model.fit(x, 1.0 + x @ coef)
    xt = rng.uniform(-0.8, 0.8, (100, 3))
    assert nmse(model.predict(xt), 1.0 + xt @ coef) < 1e-3


def test_distance_metric_adaptation_changes_fields_and_keeps_accuracy(data_2d):
    x, y, xt, yt = data_2d
    model = LWPR(init_D=10.0, update_D=True, norm_in=1.0, norm_out=1.0, n_passes=3, seed=0).fit(x, y)
    d = np.einsum("kii->ki", model.M_[: model._K]) ** 2
    assert not np.allclose(d, 10.0)  # the metrics moved away from init_D
    assert nmse(model.predict(xt), yt) < 0.05


def synthetic_18d(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """18-D inputs of which 4 matter (a low-dimensional manifold in a high-dimensional space), 6 outputs."""
    x = rng.uniform(-1, 1, (n, 18))
    a, b, c, d = x[:, 0], x[:, 3], x[:, 7], x[:, 12]
    y = np.stack(
        [np.sin(a) + 0.5 * b, a * b, np.cos(c) - d, 0.3 * a + 0.2 * c**2, np.tanh(b + d), 0.5 * a - 0.5 * d], axis=1
    )
    return x, y


def test_learns_an_18d_to_6d_mapping():
    rng = np.random.default_rng(2)
    x, y = synthetic_18d(2500, rng)
    xt, yt = synthetic_18d(400, rng)
    relevant = np.full(18, 0.01)
    relevant[[0, 3, 7, 12]] = 4.0  # small fields where the function varies, wide elsewhere
    small = LWPR(init_D=relevant, update_D=False, norm_in=1.0, norm_out=1.0, n_passes=1, seed=0).fit(x[:150], y[:150])
    model = LWPR(init_D=relevant, update_D=False, norm_in=1.0, norm_out=1.0, n_passes=2, seed=0).fit(x, y)
    pred = model.predict(xt)
    assert pred.shape == (400, 6)
    errors = [nmse(pred[:, j], yt[:, j]) for j in range(6)]
    assert max(errors) < 0.15 and np.mean(errors) < 0.05, errors
    small_errors = [nmse(small.predict(xt)[:, j], yt[:, j]) for j in range(6)]
    assert np.mean(errors) < np.mean(small_errors)


def test_partial_fit_is_online_fit_without_shuffle(data_2d):
    x, y, xt, _ = data_2d
    batch = LWPR(init_D=10.0, norm_in=1.0, norm_out=1.0, shuffle=False).fit(x[:300], y[:300])
    online = LWPR(init_D=10.0, norm_in=1.0, norm_out=1.0)
    for start in range(0, 300, 50):
        online.partial_fit(x[start : start + 50], y[start : start + 50])
    np.testing.assert_allclose(online.predict(xt), batch.predict(xt), rtol=1e-12, atol=1e-12)


def test_state_round_trip_gives_identical_predictions(data_2d):
    x, y, xt, _ = data_2d
    model = LWPR(init_D=10.0, norm_in=1.0, norm_out=1.0, seed=3).fit(x[:400], y[:400])
    arrays, meta = model.get_state()
    assert all(isinstance(v, np.ndarray) and v.dtype != object for v in arrays.values())
    import json

    restored = LWPR.from_state(arrays, json.loads(json.dumps(meta)))
    np.testing.assert_array_equal(restored.predict(xt), model.predict(xt))
    restored.partial_fit(x[400:450], y[400:450])  # can keep learning after loading
    model.partial_fit(x[400:450], y[400:450])
    np.testing.assert_array_equal(restored.predict(xt), model.predict(xt))


def test_same_seed_same_model_and_other_seed_differs(data_2d):
    x, y, xt, _ = data_2d
    a = LWPR(init_D=10.0, norm_in=1.0, norm_out=1.0, seed=5).fit(x[:300], y[:300]).predict(xt)
    b = LWPR(init_D=10.0, norm_in=1.0, norm_out=1.0, seed=5).fit(x[:300], y[:300]).predict(xt)
    c = LWPR(init_D=10.0, norm_in=1.0, norm_out=1.0, seed=6).fit(x[:300], y[:300]).predict(xt)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)  # the presentation order differs


def test_bad_input_is_rejected():
    model = LWPR()
    with pytest.raises(RuntimeError, match="before fit"):
        model.predict(np.zeros((1, 2)))
    with pytest.raises(ValueError, match="NaN"):
        model.fit(np.array([[np.nan, 0.0]]), np.array([1.0]))
    with pytest.raises(ValueError, match="init_D"):
        LWPR(init_D=-1.0).fit(np.zeros((3, 2)), np.zeros(3))
    model = LWPR(init_D=1.0).fit(np.random.default_rng(0).normal(size=(20, 2)), np.zeros(20))
    with pytest.raises(ValueError, match="shape"):
        model.predict(np.zeros((1, 3)))


def test_prediction_uses_the_active_fields_and_falls_back_far_from_them(data_2d):
    x, y, xt, _ = data_2d
    model = LWPR(init_D=50.0, update_D=False, norm_in=1.0, norm_out=1.0, seed=0).fit(x[:400], y[:400])
    far = np.array([[30.0, -30.0]])
    queries = np.vstack([xt[:50], far])
    # One batch (active fields of all rows together) equals row by row.
    rows = np.array([model.predict(q[None])[0] for q in queries])
    np.testing.assert_allclose(model.predict(queries), rows, rtol=1e-12, atol=1e-12)
    # The reference: the activation-weighted mean of all fields' local models (no selection).
    k = model._K
    xn = xt[:50] / model.norm_in_
    w = np.exp(-0.5 * (((xn[:, None, :] - model.c_[None, :k]) * np.einsum("kii->ki", model.M_[:k])) ** 2).sum(-1))
    z = xn[:, None, :] - model.x0_[None, :k]
    yk = np.broadcast_to(model.beta0_[:k], w.shape).copy()
    for r in range(int(model.nproj_[:k].max())):
        unit = model.U_[:k, r] / np.maximum(np.linalg.norm(model.U_[:k, r], axis=1), 1e-300)[:, None]
        s = np.einsum("nkd,kd->nk", z, unit) * (r < model.nproj_[:k])
        yk += s * model.beta_[:k, r]
        z = z - s[:, :, None] * model.P_[None, :k, r]
    used = np.where(w > model.w_cutoff, w, 0.0)
    np.testing.assert_allclose(rows[:50], (used * yk).sum(1) / used.sum(1), rtol=1e-9, atol=1e-12)
    # Far from every field: the offset of the nearest field, not an extrapolated linear model.
    nearest = np.argmin((((far - model.c_[:k]) * np.einsum("kii->ki", model.M_[:k])) ** 2).sum(-1))
    assert rows[-1] == pytest.approx(model.beta0_[nearest] * model.norm_out_[0])


def frozen_reference_data() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(11)
    x = rng.uniform(-1.0, 1.0, (400, 3))
    y = np.stack([np.sin(2.0 * x[:, 0]) + x[:, 1] * x[:, 2], np.cos(1.5 * x[:, 1]) - 0.5 * x[:, 0] ** 2], axis=1)
    queries = np.vstack([rng.uniform(-0.9, 0.9, (5, 3)), [[4.0, -4.0, 4.0]]])  # the last: nearest-field fallback
    return x, y, queries


# Fields per output and predictions at the queries of frozen_reference_data(), recorded from the
# numpy implementation that the compiled kernels replaced (commit e9aae54): the same model to rounding.
FROZEN_MODELS = {
    "fixed_diagonal": (
        {"init_D": [6.0, 4.0, 2.0], "update_D": False},
        [8, 8],
        [
            [0.9495902042088387, 0.3496668497178597],
            [-0.7847793813265268, 0.619307037089523],
            [1.136659794633523, 0.47335145998784695],
            [-0.6346137855783966, 0.42227748240988733],
            [-0.8031241479793506, 0.6437429015507068],
            [1.1817942699492705, 0.3288155222730653],
        ],
    ),
    "adapted_diagonal": (
        {"init_D": 6.0, "update_D": True, "w_prune": 0.8},
        [12, 15],
        [
            [0.8916242136770841, 0.3216397901415435],
            [-0.813975323341441, 0.641845723753905],
            [1.1483747093106378, 0.5293174676354752],
            [-0.6641803716008312, 0.31662248731299764],
            [-0.6842602755665865, 0.7076892387677184],
            [0.1905338652793926, 0.6068073372961384],
        ],
    ),
    "adapted_full": (
        {
            "init_D": [[6.0, 1.0, 0.0], [1.0, 5.0, 0.5], [0.0, 0.5, 4.0]],
            "diag_only": False,
            "update_D": True,
            "w_prune": 0.8,
        },
        [11, 14],
        [
            [0.9220843370118247, 0.3376614964027739],
            [-0.8448381570446918, 0.6471507337885217],
            [1.2012850578727923, 0.5841020052554933],
            [-0.7107643388130551, 0.31889846424935203],
            [-0.720615747352328, 0.6050425707067517],
            [-0.9003935073683007, 0.37820402923979624],
        ],
    ),
}


@pytest.mark.parametrize("name", sorted(FROZEN_MODELS))
def test_learns_the_frozen_reference_model(name):
    params, fields, predictions = FROZEN_MODELS[name]
    x, y, queries = frozen_reference_data()
    params = {k: np.asarray(v) if isinstance(v, list) else v for k, v in params.items()}
    model = LWPR(norm_in=1.0, norm_out=1.0, n_passes=2, seed=4, **params).fit(x, y)
    assert model.n_receptive_fields_.tolist() == fields
    np.testing.assert_allclose(model.predict(queries), predictions, rtol=1e-9, atol=1e-12)


def test_stops_adding_fields_at_max_receptive_fields(data_2d):
    x, y, xt, _ = data_2d
    model = LWPR(init_D=50.0, update_D=False, norm_in=1.0, norm_out=1.0, max_receptive_fields=7).fit(x[:300], y[:300])
    assert model._K == 7 and model.n_receptive_fields_.sum() == 7
    assert np.all(np.isfinite(model.predict(xt)))

"""The predictors behind one interface: kNN against kinematic, calibration, guard, files."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from compare.calibration import calibration_report
from compare.predictors import (
    TARGET_1SIGMA,
    TARGET_2SIGMA,
    KinematicModel,
    KnnPredictor,
    TrainingWindows,
    check_no_leakage,
    evaluate_modes,
    evaluate_predictor,
    fit_predictor,
    kinematic_model,
    knn_features,
    load_predictor,
    predictor_class,
    predictor_names,
    split_scenarios,
    window_span,
)
from compare.predictors import knn as knn_module
from compare.predictors.kinematic_model import KinematicPredictor
from compare.scenario import LaneGraph, Modes, Scenario, save_scenarios
from compare.synthetic import synthetic_suite
from us_core.errors import InputError

# Sizes of the synthetic split: 200 scenes per kind (1,400 windows) to train, another seed's
# 100 per kind (700) to evaluate; enough that the coverages are known to about ±2 points.
TRAIN_PER_KIND = 200
EVAL_PER_KIND = 100
# The calibration target of the closest mode, ± 5 points.
BAND = 0.05


@pytest.fixture(scope="module")
def split() -> tuple[list[Scenario], list[Scenario]]:
    train = synthetic_suite(0, count_per_kind=TRAIN_PER_KIND, with_modes=False)
    test = synthetic_suite(1, count_per_kind=EVAL_PER_KIND, with_modes=False)
    return train, test


@pytest.fixture(scope="module")
def knn(split: tuple[list[Scenario], list[Scenario]]) -> KnnPredictor:
    return KnnPredictor.fit(split[0])


@pytest.fixture(scope="module")
def small() -> list[Scenario]:
    return synthetic_suite(0, count_per_kind=4, with_modes=False)


@pytest.fixture(scope="module")
def small_model(small: list[Scenario]) -> KnnPredictor:
    return KnnPredictor.fit(small, neighbours=8)


@pytest.fixture(scope="module")
def queries() -> list[Scenario]:
    return synthetic_suite(1, count_per_kind=2, with_modes=False)


def _same(a: Modes, b: Modes) -> bool:
    return (
        np.array_equal(a.means, b.means)
        and np.array_equal(a.covariances, b.covariances)
        and np.array_equal(a.probabilities, b.probabilities)
    )


# --------------------------------------------------------------------------------------------
# The learned predictor against the kinematic one, on another seed
# --------------------------------------------------------------------------------------------


def test_knn_beats_the_kinematic_predictor_on_another_seed(split, knn) -> None:
    test = split[1]
    learned = evaluate_predictor(knn, test)
    kinematic = evaluate_predictor(KinematicModel.fit([]), test)
    assert learned.count == kinematic.count == len(test)
    at3 = learned.horizons.index(3.0)
    # Measured: closest mode 1.25 m against 3.68 m at 3 s; minADE 0.52 against 1.33 m.
    assert learned.closest_error[at3] < 0.5 * kinematic.closest_error[at3]
    assert learned.min_ade[at3] < 0.6 * kinematic.min_ade[at3]
    assert learned.min_fde[at3] < 0.5 * kinematic.min_fde[at3]
    assert (learned.closest_error < kinematic.closest_error).all()


def test_knn_meets_the_calibration_target_on_another_seed(split, knn) -> None:
    m = evaluate_predictor(knn, split[1])
    # Measured on seed 1: 0.40–0.43 inside 1σ and 0.85–0.88 inside 2σ at 1..6 s.
    assert np.all(np.abs(m.inside_1sigma - TARGET_1SIGMA) <= BAND), m.inside_1sigma
    assert np.all(np.abs(m.inside_2sigma - TARGET_2SIGMA) <= BAND), m.inside_2sigma
    # Over all modes the share can only grow.
    assert np.all(m.any_1sigma >= m.inside_1sigma)
    assert np.all(m.any_2sigma >= m.inside_2sigma)


def test_the_cross_fitted_calibration_is_recorded(knn) -> None:
    held = knn.held_out
    assert held["windows"] == 7 * TRAIN_PER_KIND and held["folds"] == 5
    assert held["horizons"] == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    assert np.all(np.abs(np.array(held["inside_1sigma"]) - TARGET_1SIGMA) <= BAND)
    assert np.all(np.abs(np.array(held["inside_2sigma"]) - TARGET_2SIGMA) <= BAND)
    d = knn.describe()
    assert d["predictor"] == "knn" and d["training_windows"] == 7 * TRAIN_PER_KIND
    assert "1400 windows (1400 synthetic)" in d["training_data"]
    assert set(d["parameters"]) >= {"neighbours", "modes", "bandwidth", "weights", "horizon"}
    json.dumps(d)  # JSON-ready


# --------------------------------------------------------------------------------------------
# Predictions
# --------------------------------------------------------------------------------------------


def test_predictions_are_valid_modes(small_model, queries) -> None:
    for modes in small_model.predict_many(queries):
        assert 1 <= modes.count <= 3 and modes.means.shape[1:] == (60, 2)
        assert math.isclose(float(modes.probabilities.sum()), 1.0, rel_tol=1e-12)
        assert (np.linalg.eigvalsh(modes.covariances) > 0).all()
        for i in range(modes.count):
            modes.trajectory(i)  # validated by us_core
        assert modes.predictor == "knn"


def test_the_query_future_is_never_read(small_model, queries) -> None:
    for q in queries[:4]:
        blind = q.replace(future=np.full_like(q.future, np.nan))
        assert _same(small_model.predict(q), small_model.predict(blind))


@pytest.mark.skipif(knn_features._NB is None, reason="numba is not installed or is disabled")
def test_compiled_state_fits_give_numpy_bits(monkeypatch: pytest.MonkeyPatch) -> None:
    # The knn frames (unwrapped heading and speed polynomials of every window) with numba and
    # with numpy: the same bits, including headings across ±π and 2-state histories.
    suite = synthetic_suite(0, count_per_kind=3, with_modes=False)
    wrapped = []
    for s in suite[:5]:
        h = s.history
        turned = (np.asarray(h.heading) + 3.1 + math.pi) % (2 * math.pi) - math.pi
        history = type(h)(h.xy, turned, h.speed, h.acceleration, h.yaw_rate, h.length, h.width)
        wrapped.append(s.replace(history=history))
    scenes = suite + wrapped
    kin = KinematicPredictor()
    short = KinematicPredictor(speed_fit=(0.1, 1), heading_fit=(0.1, 2))
    for k in (kin, short):
        compiled = knn_features._frames(k, scenes)
        monkeypatch.setattr(knn_features, "_NB", None)
        plain = knn_features._frames(k, scenes)
        monkeypatch.undo()
        for field in ("origin", "heading", "state", "estimates", "covariances", "spreads"):
            np.testing.assert_array_equal(getattr(compiled, field), getattr(plain, field))


@pytest.mark.skipif(knn_features._NB is None, reason="numba is not installed or is disabled")
def test_compiled_and_numpy_predictions_are_the_same(
    small_model, queries, monkeypatch: pytest.MonkeyPatch
) -> None:
    # All the compiled twins (propagation, frames, blend-calibrate-rotate) at once, end to end.
    compiled = small_model.predict_many(queries)
    for module in (knn_features, kinematic_model, knn_module):
        monkeypatch.setattr(module, "_NB", None)
    plain = small_model.predict_many(queries)
    assert len(compiled) == len(plain) == len(queries)
    for a, b in zip(compiled, plain, strict=True):
        assert _same(a, b)


@pytest.mark.skipif(knn_features._NB is None, reason="numba is not installed or is disabled")
def test_compiled_lane_features_give_numpy_bits(monkeypatch: pytest.MonkeyPatch) -> None:
    # Real candidates plus degenerate ones: repeated points (zero-length segments), a path of
    # zero length only, a reversed path, NaN and 1-point paths (ignored), no candidates.
    suite = synthetic_suite(1, count_per_kind=4, with_modes=False)
    frames = knn_features._frames(KinematicPredictor(), suite)
    cands = [list(s.candidates) for s in suite]
    for i, c in enumerate(cands):
        if i % 4 == 0 and c:
            c.append(np.repeat(np.asarray(c[0]), 2, axis=0))
        if i % 4 == 1 and c:
            c.append(np.asarray(c[0])[::-1])
        if i % 4 == 2:
            c += [np.array([[np.nan, 0.0], [1.0, 1.0]]), np.zeros((1, 2))]
    cands[3] = []
    cands[5] = [np.zeros((4, 2)) + frames.origin[5]]
    compiled = knn_features._lane_features(cands, frames.origin, frames.heading)
    monkeypatch.setattr(knn_features, "_NB", None)
    plain = knn_features._lane_features(cands, frames.origin, frames.heading)
    np.testing.assert_array_equal(compiled, plain)
    assert (plain[3] == plain[5]).all()  # no usable candidate: the straight lane


def test_alone_or_in_a_batch_the_same_modes(small_model, queries) -> None:
    batch = small_model.predict_many(queries)
    for q, b in zip(queries, batch, strict=True):
        assert _same(small_model.predict(q), b)


def _moved(s: Scenario, theta: float, shift: np.ndarray) -> Scenario:
    c, sn = math.cos(theta), math.sin(theta)
    rot = np.array([[c, -sn], [sn, c]])

    def move(p: np.ndarray) -> np.ndarray:
        return np.asarray(p, dtype=float) @ rot.T + shift

    h = s.history
    history = type(h)(
        move(h.xy), h.heading + theta, h.speed, h.acceleration, h.yaw_rate, h.length, h.width
    )
    lanes = LaneGraph({k: move(v) for k, v in s.lanes.centerlines.items()}, s.lanes.successors)
    return s.replace(
        history=history,
        future=move(s.future),
        lanes=lanes,
        candidates=[move(p) for p in s.candidates],
    )


def test_predictions_move_with_the_scene(small_model, queries) -> None:
    theta, shift = 1.1, np.array([-350.0, 720.0])
    rot = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    for q in queries[:6]:
        a = small_model.predict(q)
        b = small_model.predict(_moved(q, theta, shift))
        assert a.count == b.count
        np.testing.assert_allclose(b.means, a.means @ rot.T + shift, atol=1e-6)
        np.testing.assert_allclose(b.covariances, rot @ a.covariances @ rot.T, atol=1e-6)
        np.testing.assert_allclose(b.probabilities, a.probabilities, atol=1e-9)


def test_far_from_every_training_window_it_is_the_kinematic_prediction(small_model, queries):
    # 150 m/s: tens of bandwidths from every training window, whose kernel weights vanish.
    q = queries[0]
    h = q.history
    fast = q.replace(
        history=type(h)(h.xy, h.heading, h.speed * 0 + 150.0, h.acceleration, h.yaw_rate * 0)
    )
    learned = small_model.predict(fast)
    kinematic = KinematicPredictor().predict(fast.history)
    for mean in learned.means:
        gap = np.abs(kinematic.means - mean).max(axis=(1, 2)).min()
        # The prior is propagated every 0.5 s and interpolated (a cubic spline): centimetres
        # over the 900 m of the horizon.
        assert gap < 0.05


def test_the_interpolated_prior_is_the_kinematic_prediction(small_model, queries) -> None:
    from compare.predictors.knn import _frames, _kinematic_prior

    kin = small_model.kinematic
    frames = _frames(kin, queries)
    means, covs = _kinematic_prior(kin, frames, np.arange(len(queries)))
    state = frames.estimates.copy()
    state[:, :3] = 0.0  # the actor frame
    full, full_cov, _ = kin.propagate(state, frames.covariances, frames.spreads)
    # Measured: under 2 cm and 5 % of the largest entry (most where the held acceleration ends,
    # at 2 s, which the spline smooths) on these scenes (up to 15 m/s, turns).
    assert np.abs(means - full).max() < 0.03
    gap = np.abs(covs - full_cov).max(axis=(-2, -1))
    assert (gap <= 0.06 * np.abs(full_cov).max(axis=(-2, -1))).all()


def test_the_vectorised_state_estimates_are_the_kinematic_predictors(queries, small) -> None:
    from compare.predictors.knn import _frames

    kin = KinematicPredictor()
    short = small[0].replace(
        history=type(small[0].history)(
            *(
                np.asarray(a)[-8:]
                for a in (
                    small[0].history.xy,
                    small[0].history.heading,
                    small[0].history.speed,
                    small[0].history.acceleration,
                    small[0].history.yaw_rate,
                )
            )
        )
    )
    windows = [*queries, short, *small[:3]]  # two history lengths
    frames = _frames(kin, windows)
    for i, s in enumerate(windows):
        e = kin.estimate(s.history)
        np.testing.assert_allclose(frames.estimates[i], e.mean, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(
            frames.covariances[i], e.covariance(kin.noise), rtol=1e-9, atol=1e-12
        )
        assert math.isclose(frames.spreads[i], e.mode_spread(kin.noise), rel_tol=1e-12)


def test_fitting_is_deterministic(small, small_model, queries) -> None:
    again = KnnPredictor.fit(small, neighbours=8)
    a, b = small_model._to_arrays(), again._to_arrays()
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    for q in queries[:4]:
        assert _same(small_model.predict(q), again.predict(q))


# --------------------------------------------------------------------------------------------
# Files and the registry
# --------------------------------------------------------------------------------------------


def test_save_and_load_give_identical_predictions(small_model, queries, tmp_path: Path) -> None:
    path = small_model.save(tmp_path / "knn.npz")
    loaded = KnnPredictor.load(path)
    also = load_predictor(path)
    assert isinstance(also, KnnPredictor)
    assert json.dumps(loaded.describe()) == json.dumps(small_model.describe())
    for q, m in zip(queries, small_model.predict_many(queries), strict=True):
        assert _same(loaded.predict(q), m) and _same(also.predict(q), m)
    kin = KinematicModel.fit([])
    kpath = kin.save(tmp_path / "kinematic.npz")
    k2 = load_predictor(kpath)
    assert isinstance(k2, KinematicModel)
    assert _same(k2.predict(queries[0]), kin.predict(queries[0]))


def test_a_file_of_another_kind_or_version_is_refused(small_model, small, tmp_path) -> None:
    with pytest.raises(InputError, match="path: no predictor file"):
        KnnPredictor.load(tmp_path / "missing.npz")
    scen = save_scenarios(tmp_path / "scenarios.npz", small[:2])
    with pytest.raises(InputError, match="not a predictor file"):
        load_predictor(scen)
    kpath = KinematicModel.fit([]).save(tmp_path / "k.npz")
    with pytest.raises(InputError, match="holds a 'kinematic' predictor, not 'knn'"):
        KnnPredictor.load(kpath)
    path = small_model.save(tmp_path / "knn.npz")
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    header = json.loads(str(arrays["header"]))
    header["version"] = 99
    arrays["header"] = np.array(json.dumps(header))
    np.savez(tmp_path / "future.npz", **arrays)
    with pytest.raises(InputError, match="version 99"):
        load_predictor(tmp_path / "future.npz")
    del arrays["futures"]
    arrays["header"] = np.array(json.dumps({**header, "version": 1}))
    np.savez(tmp_path / "broken.npz", **arrays)
    with pytest.raises(InputError, match="malformed knn predictor file"):
        load_predictor(tmp_path / "broken.npz")


def test_the_registry_chooses_by_name(small) -> None:
    assert predictor_names() == ("kinematic", "knn")
    assert predictor_class("knn") is KnnPredictor
    assert predictor_class("kinematic") is KinematicModel
    with pytest.raises(InputError, match="predictor: unknown 'mdn'; valid: kinematic, knn"):
        predictor_class("mdn")
    model = fit_predictor("knn", small, neighbours=4)
    assert isinstance(model, KnnPredictor) and model.params["neighbours"] == 4


def test_the_kinematic_model_fits_its_noise_when_asked(small) -> None:
    plain = KinematicModel.fit(small)
    assert plain.training is None and plain.describe()["parameters"]["default_noise"]
    fitted = KinematicModel.fit(small[:14], calibrate=True, maxiter=30)
    assert fitted.training is not None and len(fitted.training) == 14
    assert fitted.predictor.noise != plain.predictor.noise
    assert fitted.describe()["training_windows"] == 14
    with pytest.raises(InputError, match="train: no training windows"):
        KinematicModel.fit([], calibrate=True)


# --------------------------------------------------------------------------------------------
# Bad input: one clear error
# --------------------------------------------------------------------------------------------


def _with_nan_history(s: Scenario) -> Scenario:
    bad = copy.deepcopy(s)
    bad.history.xy[3, 0] = np.nan  # after validation: arrays are writeable
    return bad


def test_no_or_too_few_windows(small) -> None:
    with pytest.raises(InputError, match="train: no training windows"):
        KnnPredictor.fit([])
    with pytest.raises(InputError, match="too little data: 5 windows"):
        KnnPredictor.fit(small[:5])
    one_track = [s.replace(scenario_id="solo", actor_id="a") for s in small[:25]]
    with pytest.raises(InputError, match="one track"):
        KnnPredictor.fit(one_track)


def test_nan_histories_and_short_futures(small, small_model) -> None:
    train = list(small)
    train[7] = _with_nan_history(train[7])
    with pytest.raises(InputError, match=r"train\[7\]: .*history.xy contains NaN"):
        KnnPredictor.fit(train)
    with pytest.raises(InputError, match=r"scenarios\[0\]: .*history.xy contains NaN"):
        small_model.predict(_with_nan_history(small[0]))
    short = list(small)
    short[2] = short[2].replace(future=short[2].future[:30])
    with pytest.raises(InputError, match=r"train\[2\]: .*needs 60 future points"):
        KnnPredictor.fit(short)


def test_another_time_step_is_refused(small, small_model) -> None:
    with pytest.raises(InputError, match="time step 0.2 s, but the model's is 0.1 s"):
        small_model.predict(small[0].replace(dt=0.2))
    mixed = list(small)
    mixed[3] = mixed[3].replace(dt=0.2)
    with pytest.raises(InputError, match=r"train\[3\]: .*time step"):
        KnnPredictor.fit(mixed)


def test_bad_options(small) -> None:
    with pytest.raises(InputError, match="unknown option"):
        KnnPredictor.fit(small, k=5)
    with pytest.raises(InputError, match="neighbours: must be an integer >= 1"):
        KnnPredictor.fit(small, neighbours=0)
    with pytest.raises(InputError, match="modes: must be 1, 2 or 3"):
        KnnPredictor.fit(small, modes=4)
    with pytest.raises(InputError, match="prior_strength"):
        KnnPredictor.fit(small, prior_strength=0.0)
    with pytest.raises(InputError, match="weights: unknown group 'map'"):
        KnnPredictor.fit(small, weights={"map": 1.0})


def test_a_place_bound_model_refuses_another_map(small) -> None:
    model = KnnPredictor.fit(small, neighbours=8, weights={"place": 1.0})
    assert model.place_bound and model.map_cells is not None
    model.predict(small[0])  # on its map
    away = _moved(small[0], 0.0, np.array([5000.0, 0.0]))
    with pytest.raises(InputError, match="not on the map this place-bound model was trained"):
        model.predict(away)
    # Without place features the model is bound to no map.
    KnnPredictor.fit(small, neighbours=8).predict(away)


# --------------------------------------------------------------------------------------------
# The leakage guard and the splits
# --------------------------------------------------------------------------------------------


def _window(
    base: Scenario, recording: str, frame: int, actor: str = "a", lift: float = 0.0
) -> Scenario:
    xy = base.history.xy + np.array([frame * 0.01, lift])  # distinct histories
    history = type(base.history)(
        xy,
        base.history.heading,
        base.history.speed,
        base.history.acceleration,
        base.history.yaw_rate,
    )
    return base.replace(scenario_id=f"{recording}@{frame}", actor_id=actor, history=history)


def test_window_spans(small) -> None:
    s = _window(small[0], "log", 49)
    assert window_span(s) == ("log", 29, 109)
    assert window_span(small[0]) == (small[0].scenario_id, None, None)


def test_the_guard_refuses_overlapping_windows(small) -> None:
    base = small[0]
    train = [_window(base, "logA", 49), _window(base, "logA", 59)]
    windows = TrainingWindows.from_scenarios(train)
    check_no_leakage(windows, [_window(base, "logA", 200), _window(base, "logB", 50)])
    for bad, why in [
        (_window(base, "logA", 69), "overlaps training window 'logA@49/a'"),
        (_window(base, "logA", 49, actor="b"), "frames 29..109 of 'logA'"),
        (train[0], "'logA@49/a' is a training window"),
        (base.replace(scenario_id="logA", actor_id="z"), "no known span"),
        (train[1].replace(scenario_id="elsewhere@3", actor_id="q"), "same history"),
    ]:
        with pytest.raises(InputError, match="1 of 2 evaluation windows overlap"):
            check_no_leakage(windows, [_window(base, "logC", 1), bad])
        with pytest.raises(InputError, match=why):
            check_no_leakage(windows, [bad])
    with pytest.raises(InputError, match="train: must be TrainingWindows"):
        check_no_leakage(train, train)


def test_evaluating_a_model_on_its_training_windows_is_refused(small, small_model) -> None:
    with pytest.raises(InputError, match="overlap the training windows"):
        evaluate_predictor(small_model, small[:3])
    evaluate_predictor(small_model, small[:3], guard=False)  # on purpose, say so


def _recordings(base: Scenario) -> list[Scenario]:
    """Three recordings, two actors each, a window every 10 frames over 200 frames."""
    return [
        _window(base, f"log{r}", frame, actor=f"a{a}", lift=10.0 * r + a)
        for r in range(3)
        for a in range(2)
        for frame in range(20, 220, 10)
    ]


@pytest.mark.parametrize("by", ["file", "scene", "time"])
def test_splits_pass_the_guard(small, by: str) -> None:
    windows = _recordings(small[0])
    train, test = split_scenarios(windows, by=by, eval_fraction=0.34, seed=3)
    assert train and test
    check_no_leakage(TrainingWindows.from_scenarios(train), test)
    keys = [s.key for s in train + test]
    assert len(set(keys)) == len(keys)
    if by == "time":
        # Every recording is cut in time; the windows across the cut are dropped.
        assert {window_span(s)[0] for s in test} == {"log0", "log1", "log2"}
        assert len(train) + len(test) < len(windows)
    else:
        assert len(train) + len(test) == len(windows)
        held = {window_span(s)[0] for s in test}
        assert held.isdisjoint({window_span(s)[0] for s in train})
    assert split_scenarios(windows, by=by, eval_fraction=0.34, seed=3) == (train, test)


def test_a_synthetic_split_by_scene(small) -> None:
    train, test = split_scenarios(small, by="scene", eval_fraction=0.25, seed=0)
    assert len(train) + len(test) == len(small) and len(test) == 7
    check_no_leakage(TrainingWindows.from_scenarios(train), test)


def test_bad_splits(small) -> None:
    with pytest.raises(InputError, match="by: unknown 'day'"):
        split_scenarios(small, by="day")
    with pytest.raises(InputError, match="eval_fraction"):
        split_scenarios(small, eval_fraction=1.0)
    with pytest.raises(InputError, match="eval_fraction"):
        split_scenarios(small, eval_fraction=0.0)
    with pytest.raises(InputError, match="need at least 2 windows"):
        split_scenarios(small[:1])
    one = [_window(small[0], "log", f) for f in (20, 30)]
    with pytest.raises(InputError, match="need more recordings or scenes"):
        split_scenarios(one, by="file")


# --------------------------------------------------------------------------------------------
# The metrics, by a second method
# --------------------------------------------------------------------------------------------


def _line(n: int = 60) -> np.ndarray:
    return np.column_stack([np.arange(1, n + 1) * 1.0, np.zeros(n)])


def test_metrics_of_hand_made_modes(small) -> None:
    gt = _line()
    s = small[0].replace(future=gt)
    eye = np.tile(np.diag([4.0, 1.0]), (2, 60, 1, 1))
    means = np.stack([gt + [1.9, 0.0], gt + [0.0, 3.0]])
    modes = Modes(means, eye, np.array([0.7, 0.3]))
    m = evaluate_modes([s], [modes])
    np.testing.assert_allclose(m.closest_error, 1.9)
    np.testing.assert_allclose(m.min_ade, 1.9)
    np.testing.assert_allclose(m.min_fde, 1.9)
    np.testing.assert_allclose(m.inside_1sigma, 1.0)  # D² = 1.9²/4 = 0.9025
    np.testing.assert_allclose(m.any_1sigma, 1.0)
    assert math.isclose(m.mode_log_likelihood, math.log(0.7))
    dens = 0.7 * multivariate_normal([1.9, 0.0], np.diag([4.0, 1.0])).pdf([0, 0]) + 0.3 * (
        multivariate_normal([0.0, 3.0], np.diag([4.0, 1.0])).pdf([0, 0])
    )
    np.testing.assert_allclose(m.mixture_nll, -math.log(dens), rtol=1e-12)
    # 2.1 m along the 2 m axis: D² = 1.1025, outside 1σ, inside 2σ.
    far = Modes(np.stack([gt + [2.1, 0.0]]), eye[:1], np.ones(1))
    m2 = evaluate_modes([s], [far])
    np.testing.assert_allclose(m2.inside_1sigma, 0.0)
    np.testing.assert_allclose(m2.inside_2sigma, 1.0)
    # minADE at 1 s averages the first ten waypoints; a mode that is off only later.
    late = means[:1].copy()
    late[0, :10] = gt[:10]
    m3 = evaluate_modes([s], [Modes(late, eye[:1], np.ones(1))])
    assert m3.min_ade[0] == 0.0 and m3.min_fde[0] == 0.0 and m3.min_fde[5] > 0


def test_the_closest_mode_calibration_matches_compare_calibration() -> None:
    suite = synthetic_suite(2, count_per_kind=3)
    ours = evaluate_modes(suite)
    theirs = calibration_report(suite)
    np.testing.assert_allclose(ours.inside_1sigma, theirs.inside_1sigma, atol=1e-12)
    np.testing.assert_allclose(ours.inside_2sigma, theirs.inside_2sigma, atol=1e-12)


def test_modes_of_different_counts_are_padded(small, small_model) -> None:
    one = Modes(np.stack([small[1].future]), np.tile(np.eye(2), (1, 60, 1, 1)), np.ones(1))
    m = evaluate_modes(small[:2], [KinematicModel.fit([]).predict(small[0]), one])
    assert m.count == 2 and np.isfinite(m.closest_error).all()
    with pytest.raises(InputError, match="need one per scenario"):
        evaluate_modes(small[:2], [one])
    with pytest.raises(InputError, match="horizons"):
        evaluate_modes(small[:1], [one], horizons=(7.0,))


# --------------------------------------------------------------------------------------------
# Argoverse 2 end to end
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def av2_windows(shared_data: Path) -> list[Scenario]:
    # Missing data fails the test (tests/compare/conftest.py), it never skips.
    path = shared_data / "av2"
    from compare.loaders import load_av2

    return load_av2(path, window_stride=2)[0]


def test_av2_train_on_some_logs_evaluate_on_the_others(av2_windows) -> None:
    train, test = split_scenarios(av2_windows, by="file", eval_fraction=1 / 3, seed=0)
    held = {window_span(s)[0] for s in test}
    assert len(held) == 1 and held.isdisjoint({window_span(s)[0] for s in train})
    model = KnnPredictor.fit(train)
    learned = evaluate_predictor(model, test)
    kinematic = evaluate_predictor(KinematicModel.fit([]), test)
    for m in (learned, kinematic):
        assert m.count == len(test) and (m.counts == len(test)).all()
        for name in ("closest_error", "min_ade", "min_fde", "inside_1sigma", "mixture_nll"):
            assert np.isfinite(getattr(m, name)).all(), name
    # Sane short-term accuracy on real tracks (measured 0.4–0.5 m at 1 s).
    assert learned.closest_error[0] < 1.0
    assert model.describe()["training_windows"] == len(train)
    with pytest.raises(InputError, match="overlap the training windows"):
        evaluate_predictor(model, train[:5])

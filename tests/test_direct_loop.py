"""The direct loop's recording: preallocated rows, uncertainty columns computed after the run."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from skidbench.bench.estimator_choice import make_estimator
from skidbench.bench.sensors import make_sensors
from skidbench.bench.simulate import run_direct
from skidbench.bench.timeseries import CONTROL_COLUMNS, PLANT_COLUMNS, Recorder, plant_row
from skidbench.controllers.uncertainty import estimate_sd, nees3


class Recording:
    """Wraps an estimator and keeps every estimate and the truth it was given."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.seen: list = []

    def reset(self) -> None:
        self.inner.reset()

    def update(self, sample):
        est = self.inner.update(sample)
        self.seen.append((est, sample.reference_velocity))
        return est


def test_uncertainty_columns_equal_the_per_cycle_formulas(scenario) -> None:
    sc = replace(scenario, motion=replace(scenario.motion, L1=0.5, L2=0.5, settle_time=0.2))
    probe = Recording(make_estimator(sc, "ekf"))
    res = run_direct(sc, "B", estimator=probe, sensors=make_sensors(sc))
    a = res.recorder.arrays()
    assert len(probe.seen) == len(res.recorder)
    sd_cols = ["vx_hat_sd", "vy_hat_sd", "Omega_hat_sd"] + [f"shat_sd{j}" for j in range(1, 5)]
    got = np.column_stack([a[c] for c in sd_cols])
    want = np.array([estimate_sd(est, sc.robot.geometry) for est, _ in probe.seen])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=0)
    want_nees = np.array([nees3(est, truth) for est, truth in probe.seen])
    np.testing.assert_allclose(a["nees3"], want_nees, rtol=1e-9)
    assert np.all(np.isfinite(a["nees3"])) and np.all(got > 0)


def test_ideal_estimator_leaves_the_uncertainty_columns_nan(scenario) -> None:
    sc = replace(scenario, motion=replace(scenario.motion, L1=0.3, L2=0.3, settle_time=0.1))
    a = run_direct(sc, "A").recorder.arrays()
    for c in ("vx_hat_sd", "shat_sd4", "nees3"):
        assert np.all(np.isnan(a[c])), c
    assert np.all(np.isfinite(a["vx_hat"]))


def test_direct_loop_rows_are_the_plant_observation(scenario) -> None:
    """The recorded plant columns of the last row equal a snapshot of the final plant."""
    from skidbench.bench.plant.plant import Plant

    sc = replace(scenario, motion=replace(scenario.motion, L1=0.3, L2=0.3, settle_time=0.1))
    plant = Plant(sc)
    res = run_direct(sc, "D", plant=plant)
    last = res.recorder.rows[-1]
    assert last[:len(PLANT_COLUMNS)] == pytest.approx(plant_row(plant.snapshot()), rel=1e-15)
    assert res.recorder.columns == PLANT_COLUMNS + CONTROL_COLUMNS


def test_recorder_grows_and_keeps_rows() -> None:
    rec = Recorder(["a", "b"], capacity=1)
    for i in range(5):
        rec.add([i, 2 * i])
    block = rec.reserve(3)
    assert np.all(np.isnan(block))
    block[:] = [[10, 11], [12, 13], [14, 15]]
    rec.add((16.0, 17.0))
    assert len(rec) == 9
    assert rec.rows[4] == [4.0, 8.0] and rec.rows[-1] == [16.0, 17.0]
    a = rec.arrays()
    assert a["b"].tolist() == [0, 2, 4, 6, 8, 11, 13, 15, 17]
    a["a"][0] = 99.0  # arrays are copies
    assert rec.rows[0][0] == 0.0
    with pytest.raises(ValueError):
        rec.add([1.0])
    rec.rows = [[1.0, 2.0]]
    assert len(rec) == 1 and rec.arrays()["a"].tolist() == [1.0]


def test_recorder_expect_view_and_adopt() -> None:
    """``expect`` allocates once and keeps rows; ``view`` is the rows read-only, no copy;
    ``adopt`` takes an array as it is and checks its shape."""
    rec = Recorder(["a", "b"], capacity=1)
    rec.add([1.0, 2.0])
    rec.expect(100)
    data = rec._data
    for i in range(99):
        rec.add([i, -i])
    assert rec._data is data and len(rec) == 100 and rec.rows[0] == [1.0, 2.0]
    rec.expect(10)  # fewer than held: nothing changes
    assert rec._data is data
    v = rec.view()
    assert v.shape == (100, 2) and np.shares_memory(v, data) and v[-1].tolist() == [98, -98]
    with pytest.raises(ValueError):
        v[0, 0] = 5.0
    rec.add([7.0, 8.0])  # the recorder itself stays writable
    assert rec.rows[-1] == [7.0, 8.0]
    m = np.arange(6.0).reshape(3, 2)
    adopted = Recorder.adopt(["a", "b"], m)
    assert adopted._data is m and len(adopted) == 3
    adopted.add([9.0, 9.0])  # grows like any recorder
    assert adopted.rows == [[0, 1], [2, 3], [4, 5], [9, 9]]
    assert len(Recorder.adopt(["a", "b"], np.empty((0, 2)))) == 0
    with pytest.raises(ValueError):
        Recorder.adopt(["a", "b", "c"], m)


def test_recorder_column_views_are_the_arrays_without_a_copy() -> None:
    rec = Recorder(["a", "b"], capacity=1)
    for i in range(5):
        rec.add([i, 0.5 * i])
    views, arrays = rec.column_views(), rec.arrays()
    assert list(views) == list(arrays) == ["a", "b"]
    for name in views:
        assert views[name].tolist() == arrays[name].tolist()
        assert views[name].strides == arrays[name].strides  # same layout: same reductions
        assert np.shares_memory(views[name], rec._data)
    with pytest.raises(ValueError):
        views["a"][0] = 1.0


def test_recorder_packs_a_list_row_as_numpy_stores_it() -> None:
    """A list or tuple row (packed into the row's bytes) holds the float64 values numpy's
    assignment would: floats, ints, bools, numpy scalars, NaN, infinities, -0.0, big ints."""
    rng = np.random.default_rng(5)
    values = [1.5, -0.0, float("nan"), float("inf"), -float("inf"), 7, True, 2**60 + 1,
              np.float32(0.1), np.float64(-3.25), np.int64(-9), 5e-324, 1.7976931348623157e308]
    rows = [values, tuple(reversed(values)), rng.normal(size=len(values)).tolist()]
    rec = Recorder([f"c{i}" for i in range(len(values))], capacity=1)
    want = np.empty((len(rows), len(values)))
    for k, row in enumerate(rows):
        rec.add(row)  # grows on the way: the packing follows the new array
        want[k] = row
    assert rec.matrix().tobytes() == want.tobytes()
    with pytest.raises(ValueError):
        rec.add(values[:-1])
    import copy
    import pickle

    for twin in (pickle.loads(pickle.dumps(rec)), copy.deepcopy(rec)):  # campaign workers
        assert twin.columns == rec.columns and twin.matrix().tobytes() == want.tobytes()
        twin.add(values)  # and it records on
        assert len(twin) == len(rec) + 1 and len(rec) == len(rows)


def test_recorder_takes_what_numpy_takes_and_ships_only_its_rows() -> None:
    """None and numeric strings (struct refuses them) convert as numpy converts them; an
    F-ordered array can be set as the rows; a pickle holds the written rows only."""
    import pickle

    rec = Recorder(["a", "b"])
    rec.expect(1000)
    rec.add([1.0, None])
    rec.add(("2.5", 3))
    assert rec.matrix().tobytes() == np.array([[1.0, np.nan], [2.5, 3.0]]).tobytes()
    assert len(pickle.dumps(rec)) < 2000  # not the 1000 rows allocated
    twin = pickle.loads(pickle.dumps(rec))
    twin.add([4.0, 5.0])
    assert twin.rows[1:] == [[2.5, 3.0], [4.0, 5.0]]
    empty = pickle.loads(pickle.dumps(Recorder(["a", "b"])))
    empty.add([1.0, 2.0])
    assert empty.rows == [[1.0, 2.0]]
    rec.rows = np.array([[1.0, 2.0], [3.0, 4.0]], order="F")
    rec.add([5.0, 6.0])
    assert rec.rows == [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]


def test_recorder_csv_format(tmp_path) -> None:
    rec = Recorder(["t", "x"])
    rec.add([0.1, math.pi])
    rec.add([0.2, float("nan")])
    path = tmp_path / "ts.csv"
    rec.write_csv(path)
    assert path.read_text().splitlines() == ["t,x", "0.1,3.14159265", "0.2,nan"]

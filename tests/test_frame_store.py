"""FrameStore: per-frame rows bounded in memory (spilled to the run folder), read back exactly."""

from __future__ import annotations

import copy
import math
import pickle

import numpy as np
import pytest

from gcs.core import frame_store
from gcs.core.frame_store import FrameStore, read_spill
from gcs.core.metrics import FlightLog, compute_metrics
from gcs.core.scenarios import get_scenario
from gcs.station.flight_log import FRAME_COLUMNS, FrameRecorder, timing_summary

COLUMNS = ("t_s", "a", "b", "c")


def _rows(n: int, width: int = len(COLUMNS), seed: int = 1) -> list[tuple[float, ...]]:
    """Rows of awkward floats (NaN, inf, negative zero, tiny and huge) as Python tuples."""
    rng = np.random.default_rng(seed)
    values = rng.normal(size=(n, width)) * 10.0 ** rng.integers(-300, 300, size=(n, width))
    values[::7, 1] = math.nan
    values[::11, 2] = math.inf
    values[::13, 3 % width] = -0.0
    values[:, 0] = np.arange(n) * 0.01
    return [tuple(float(v) for v in row) for row in values]


def _old_array(rows: list[tuple[float, ...]], width: int) -> np.ndarray:
    """What the list-of-tuples recorders returned."""
    return np.array(rows, dtype=float).reshape(-1, width)


def _assert_bitwise_equal(a: np.ndarray, b: np.ndarray) -> None:
    assert a.dtype == b.dtype == np.float64 and a.shape == b.shape
    assert a.tobytes() == b.tobytes()


def test_spilling_store_keeps_at_most_one_block_in_memory_and_reads_back_exactly(tmp_path):
    rows = _rows(50_000)
    spill = tmp_path / "t.spill"
    store = FrameStore(COLUMNS, spill_path=spill)
    block = store.block_rows
    one_block_bytes = block * len(COLUMNS) * 8
    most_in_memory = 0
    for row in rows:
        store.append(row)
        most_in_memory = max(most_in_memory, store.rows_in_memory)
        assert store.memory_bytes == one_block_bytes
    assert most_in_memory == block - 1  # a full block is written out at once
    assert len(store) == 50_000
    assert store.spilled_rows == (50_000 // block) * block
    assert store.rows_in_memory == 50_000 % block
    assert spill.stat().st_size == store.spilled_rows * len(COLUMNS) * 8
    _assert_bitwise_equal(store.array(), _old_array(rows, len(COLUMNS)))
    np.testing.assert_array_equal(store.column("b"), [r[2] for r in rows])
    for i in (0, 1, block - 1, block, 3 * block + 5, 49_999, -1, -block - 3):
        assert np.array_equal(store[i], rows[i], equal_nan=True)
    with pytest.raises(IndexError):
        store[50_000]


def test_store_without_spill_path_holds_the_same_rows_in_memory(tmp_path):
    rows = _rows(50_000)
    store = FrameStore(COLUMNS)
    for row in rows:
        store.append(row)
    assert store.rows_in_memory == len(store) == 50_000
    assert store.spilled_rows == 0
    # numpy blocks: 8 bytes a value, at most one block of slack
    assert store.memory_bytes <= (50_000 + store.block_rows) * len(COLUMNS) * 8
    _assert_bitwise_equal(store.array(), _old_array(rows, len(COLUMNS)))
    assert np.array_equal(store[-1], rows[-1], equal_nan=True)
    assert np.array_equal(store[store.block_rows], rows[store.block_rows], equal_nan=True)
    assert list(tmp_path.iterdir()) == []


def test_spill_file_appears_only_once_a_block_is_full(tmp_path):
    spill = tmp_path / "t.spill"
    store = FrameStore(COLUMNS, spill_path=spill, block_rows=8)
    for row in _rows(7):
        store.append(row)
    assert not spill.exists()  # a short flight leaves no spill file behind
    store.append(_rows(1)[0])
    assert spill.exists() and store.rows_in_memory == 0


def test_load_spill_deletes_the_file_and_keeps_every_row(tmp_path):
    rows = _rows(1000)
    spill = tmp_path / "t.spill"
    store = FrameStore(COLUMNS, spill_path=spill, block_rows=64)
    for row in rows[:900]:
        store.append(row)
    store.close()  # the station closes its stores before writing the run's files
    for row in rows[900:]:
        store.append(row)  # appends to the spill file, does not truncate it
    assert store.spilled_rows == 960
    store.load_spill()
    assert not spill.exists() and store.spill_path is None
    assert len(store) == 1000 and store.rows_in_memory == 1000
    _assert_bitwise_equal(store.array(), _old_array(rows, len(COLUMNS)))
    assert np.array_equal(store[500], rows[500], equal_nan=True)
    store.load_spill()  # twice is harmless
    store.append(rows[0])
    assert len(store) == 1001 and not spill.exists()


def test_a_crash_keeps_the_spilled_rows_on_disk(tmp_path):
    rows = _rows(300)
    spill = tmp_path / "t.spill"
    store = FrameStore(COLUMNS, spill_path=spill, block_rows=100)
    for row in rows:
        store.append(row)
    del store  # never closed, never loaded: what a killed station leaves
    on_disk = read_spill(spill, len(COLUMNS))
    _assert_bitwise_equal(on_disk, _old_array(rows, len(COLUMNS)))
    with open(spill, "ab") as fh:
        fh.write(b"\0" * 8)  # a torn last row
    assert read_spill(spill, len(COLUMNS)).shape == (300, len(COLUMNS))


def test_rows_of_the_wrong_length_are_refused(tmp_path):
    store = FrameStore(COLUMNS)
    with pytest.raises(ValueError):
        store.append((1.0,))  # numpy alone would broadcast it over the row
    with pytest.raises(ValueError):
        store.append((1.0,) * (len(COLUMNS) + 1))
    assert len(store) == 0


def test_copies_and_pickles_hold_all_rows(tmp_path):
    rows = _rows(500)
    store = FrameStore(COLUMNS, spill_path=tmp_path / "t.spill", block_rows=64)
    for row in rows:
        store.append(row)
    for clone in (copy.deepcopy(store), pickle.loads(pickle.dumps(store))):
        assert clone.spill_path is None and len(clone) == 500
        _assert_bitwise_equal(clone.array(), store.array())
        clone.append(rows[0])
        assert len(clone) == 501 and len(store) == 500


def test_numpy_reads_a_store_as_its_array():
    store = FrameStore(("age_s",))
    for v in (0.001, 0.002, 0.004):
        store.append((v,))
    np.testing.assert_array_equal(np.asarray(store).ravel(), [0.001, 0.002, 0.004])


# ----------------------------------------------------------- the station's recorders


def test_frame_recorder_spills_and_saves_the_frames_npz_of_the_old_recorder(tmp_path):
    rows = _rows(10_000, width=len(FRAME_COLUMNS), seed=2)
    spill = tmp_path / "frames.spill"
    rec = FrameRecorder(spill_path=spill)
    plain = FrameRecorder()
    for row in rows:
        rec.add(*row)
        plain.add(*row)
    assert rec.store.rows_in_memory < rec.store.block_rows and spill.exists()
    ages = [0.001 * (i % 7) for i in range(5000)]
    summary = timing_summary(rec, np.array(ages))
    assert repr(summary) == repr(timing_summary(plain, ages))  # NaN medians included
    rec.save(tmp_path / "frames.npz")
    assert not spill.exists()
    saved = np.load(tmp_path / "frames.npz")
    old = _old_array(rows, len(FRAME_COLUMNS))
    assert saved.files == list(FRAME_COLUMNS)
    for i, name in enumerate(FRAME_COLUMNS):
        _assert_bitwise_equal(saved[name], old[:, i])
    assert len(rec) == 10_000
    _assert_bitwise_equal(rec.array(), old)  # still readable after the save


def test_flight_log_with_spill_gives_the_metrics_of_the_in_memory_log(tmp_path, monkeypatch):
    monkeypatch.setattr(frame_store, "DEFAULT_BLOCK_ROWS", 256)
    scenario = get_scenario("knock")
    spill = tmp_path / "flight_log.spill"
    spilled, plain = FlightLog(spill_path=spill), FlightLog()
    rng = np.random.default_rng(3)
    for i in range(int(scenario.duration_s * 100)):
        t = i * 0.01
        pos = (0.01 * math.sin(t), 0.005 * rng.normal(), 1.0 + 0.001 * rng.normal())
        r, s = 0.02 * math.exp(-t) * math.cos(3 * t), 0.001 * rng.normal()
        for log in (spilled, plain):
            log.append(t, pos, (0.0, 0.0, 1.0), r, s, 0.05 * math.exp(-t), 0.01, -0.02)
    assert spilled.rows.rows_in_memory < spilled.rows.block_rows and spill.exists()
    assert np.array_equal(spilled.rows[-1], plain.rows[-1], equal_nan=True)
    for log in (spilled, plain):
        log.finished = True
    assert repr(compute_metrics(spilled, scenario)) == repr(compute_metrics(plain, scenario))
    _assert_bitwise_equal(spilled.array, plain.array)
    spilled.load_spill()
    assert not spill.exists()
    _assert_bitwise_equal(spilled.pos_m, plain.pos_m)


@pytest.mark.realtime
def test_station_spills_during_a_flight_and_cleans_up_after_ctrl_c(tmp_path, monkeypatch):
    """A real-time --sim flight with 64-row blocks, stopped like Ctrl-C mid-mission."""
    from gcs.station.config import load_config, with_overrides
    from gcs.station.flight import FlightPlan, SimRequest, fly, open_run
    from gcs.station.mission import load_mission
    from vehicle_sim.params import SimParams

    monkeypatch.setattr(frame_store, "DEFAULT_BLOCK_ROWS", 64)
    toml = tmp_path / "flypend.toml"
    toml.write_text(f'[station]\nruns_dir = "{tmp_path / "runs"}"\nrerun = "off"\n')
    config = with_overrides(
        load_config(toml), station={"hover_thrust_norm": SimParams().hover_thrust_norm}
    )
    seen = {"most_in_memory": 0, "spill_files": set()}

    class _Watch:
        """The receiver, watching the station's stores at every poll."""

        def __init__(self, inner, station_box):
            self.inner, self.box = inner, station_box

        counters = property(lambda self: self.inner.counters)

        def fileno(self):
            return self.inner.fileno()

        def close(self):
            self.inner.close()

        def poll(self):
            station = self.box.get("station")
            if station is not None:
                stores = (station.frames.store, station.log.rows, station.setpoint_ages)
                most = max(s.rows_in_memory for s in stores)
                seen["most_in_memory"] = max(seen["most_in_memory"], most)
                folder = station.settings.run_files.folder
                seen["spill_files"] |= {p.name for p in folder.glob("*.spill")}
                if len(station.log) >= 300 and not station.supervisor.interrupted:
                    station.request_stop()  # what the SIGINT handler does
            return self.inner.poll()

    box: dict = {}
    plan = FlightPlan(
        config=config,
        mission=load_mission("hover", None),
        run_files=open_run(config.station.runs_dir),
        sim=SimRequest(seed=3),
        echo=None,
        wrap_mocap=lambda receiver: _Watch(receiver, box),
        on_start=lambda station, _sim: box.update(station=station),
        max_wall_s=120.0,
    )
    result = fly(plan)
    folder = plan.run_files.folder
    assert result.interrupted
    assert seen["spill_files"] == {"frames.spill", "flight_log.spill", "setpoint_ages.spill"}
    assert 0 < seen["most_in_memory"] < 64
    assert list(folder.glob("*.spill")) == []
    assert len(result.frames) > 300 and len(result.log) >= 300
    saved = np.load(folder / "frames.npz")
    for i, name in enumerate(FRAME_COLUMNS):
        _assert_bitwise_equal(saved[name], result.frames.array()[:, i])
    assert len(result.setpoint_ages_s) >= result.timing["setpoints"] > 64
    assert (folder / "metrics.json").exists()
    assert repr(compute_metrics(result.log, plan.mission)) == repr(result.metrics)

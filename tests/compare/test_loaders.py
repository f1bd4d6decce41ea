"""Real-data loaders on ../shared/data, windowing rules, and clear errors on bad files."""

from __future__ import annotations

import json
import math
import shutil
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.feather as pf
import pyarrow.parquet as pq
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from compare.lanes import mean_distance, project_polyline
from compare.loaders import load_av2, load_interaction, read_av2_map, read_lanelet2_map
from compare.loaders.common import (
    REASONS,
    SkipReport,
    Track,
    build_scenarios,
    estimate_kinematics,
)
from compare.scenario import LaneGraph, load_scenarios, save_scenarios
from us_core import InputError

FORECAST = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
LOG_LEFT = "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"  # sensor/val: the ego turns left
LOG_RIGHT = "adcf7d18-0510-35b0-a2fa-b4cea13a6d76"  # sensor_dataset_logs
SCENE = "TestScenarioForScripts"


@pytest.fixture(scope="module")
def av2(shared_data: Path):
    return load_av2(shared_data / "av2")


@pytest.fixture(scope="module")
def interaction(shared_data: Path):
    return load_interaction(shared_data / "interaction_format")


def _travel(points: np.ndarray) -> float:
    return float(np.hypot(*np.diff(points[::5], axis=0).T).sum())


# ---------------------------------------------------------------------------------------------
# Argoverse 2 on the shared sample data
# ---------------------------------------------------------------------------------------------


def test_av2_counts(av2):
    scenarios, report = av2
    # NOTICE.md: "Moving vehicle tracks of at least 8 s: about 37 in all". Counting vehicle tracks
    # of at least 81 samples (2 s + 6 s) with an 8 s window of at least 10 m travel gives 36:
    # 20 in log 7fab2350 (19 annotated + the ego), 12 in log adcf7d18 (11 + a bus; its ego is
    # one of them), 4 in the forecasting scenario. The 37th of the notes is the towed trailer
    # behind the truck cab of log 7fab2350, which moves but is not a vehicle of its own here.
    assert report.moving_tracks == 36
    # 4 of them drive only where the cropped maps have no lane within the gates (3.5 m, 45°):
    # 139544 (forecasting), e035e228 and 27c0efd0 (adcf7d18), a409f36b (7fab2350).
    assert report.kept_tracks == 32
    # One window per second of each track (t0 anchored at the end of the track).
    by_log = Counter(s.scenario_id.split("@")[0] for s in scenarios)
    assert by_log == {FORECAST: 9, LOG_LEFT: 124, LOG_RIGHT: 59}
    assert len(scenarios) == report.kept == 192
    counts = report.counts()
    assert set(counts) == set(REASONS)
    assert counts["off the map"] == 8
    assert counts["too short"] > 0 and counts["stationary"] > 0 and counts["not a vehicle"] > 0
    assert len({s.key for s in scenarios}) == len(scenarios)


def test_av2_scenarios_are_well_formed(av2):
    scenarios, _ = av2
    for s in scenarios:
        assert s.source == "av2" and s.goal_choice == "oracle" and s.modes is None and s.dt == 0.1
        assert s.history.xy.shape == (21, 2) and s.future.shape == (60, 2)
        assert _travel(np.vstack([s.history.xy, s.future])) >= 10.0
        assert s.history.type in {"vehicle", "bus", "truck", "large_vehicle"}
        # The oracle, checked with shapely: the smallest mean distance, and within 100 m.
        ref = [
            shapely.distance(shapely.LineString(c), shapely.points(s.future)).mean()
            for c in s.candidates
        ]
        assert s.goal_index == int(np.argmin(ref)) and ref[s.goal_index] <= 100.0
        # Every candidate starts 5 m (of arc) behind the actor's projection.
        for c in s.candidates:
            assert project_polyline(c, s.position).arcs[0] == pytest.approx(5.0, abs=1e-6)
        assert s.lanes.centerlines  # the lanes around the actor travel with the scenario
        assert s.maneuver in {"left", "right", "u-turn", "straight", "lane-change"}


def test_av2_left_turn_is_the_ego_of_log_7fab2350(av2):
    scenarios, _ = av2
    left = {(s.scenario_id.split("@")[0], s.actor_id) for s in scenarios if s.maneuver == "left"}
    assert left == {(LOG_LEFT, "ego")}
    # Second method: the future's final direction (last 5 m) against the current heading.
    for s in scenarios:
        if s.maneuver == "left":
            end = (
                s.future[-1]
                - s.future[np.flatnonzero(np.hypot(*(s.future - s.future[-1]).T) >= 5.0)[-1]]
            )
            turn = math.remainder(math.atan2(end[1], end[0]) - s.history.heading[-1], math.tau)
            assert turn > math.radians(30.0)


def test_av2_right_turns_are_in_log_adcf7d18(av2):
    scenarios, _ = av2
    right = {
        (s.scenario_id.split("@")[0], s.actor_id[:8]) for s in scenarios if s.maneuver == "right"
    }
    # The notes' right turn is 591c1c70 (−87° over the log). 41269c43 drives an S-bend (+89°,
    # then −80°), whose second half is a right turn too.
    assert (LOG_RIGHT, "591c1c70") in right
    assert right <= {(LOG_RIGHT, "591c1c70"), (LOG_RIGHT, "41269c43")}


def test_av2_forecasting_benchmark_window_matches_the_parquet(av2, shared_data):
    scenarios, _ = av2
    by_key = {s.key: s for s in scenarios}
    s = by_key[f"{FORECAST}@49/138951"]  # the focal track at the benchmark's t = 0
    t = pq.read_table(
        shared_data / "av2/forecasting_scenarios" / FORECAST / f"scenario_{FORECAST}.parquet"
    ).to_pydict()
    rows = {
        st_: i
        for i, (tid, st_) in enumerate(zip(t["track_id"], t["timestep"], strict=True))
        if tid == "138951"
    }
    hist = [rows[k] for k in range(29, 50)]
    fut = [rows[k] for k in range(50, 110)]
    xy = np.c_[t["position_x"], t["position_y"]]
    np.testing.assert_array_equal(s.history.xy, xy[hist])
    np.testing.assert_array_equal(s.future, xy[fut])
    np.testing.assert_array_equal(s.history.heading, np.array(t["heading"])[hist])
    speed = np.hypot(np.array(t["velocity_x"]), np.array(t["velocity_y"]))[hist]
    np.testing.assert_allclose(s.history.speed, speed)
    assert t["focal_track_id"][0] == "138951"


def test_av2_sensor_cuboids_reach_the_city_frame(av2, shared_data):
    scenarios, _ = av2
    log = shared_data / "av2/sensor/val" / LOG_LEFT
    ann = pf.read_table(log / "annotations.feather").to_pydict()
    poses = pf.read_table(log / "city_SE3_egovehicle.feather").to_pydict()
    sweeps = np.unique(ann["timestamp_ns"])
    pose_at = {ts: i for i, ts in enumerate(poses["timestamp_ns"])}
    checked = 0
    for s in scenarios:
        if not s.scenario_id.startswith(LOG_LEFT) or s.actor_id == "ego":
            continue
        frame = int(s.scenario_id.split("@")[1])
        ts = sweeps[frame]
        (row,) = [
            i
            for i, (a, b) in enumerate(zip(ann["track_uuid"], ann["timestamp_ns"], strict=True))
            if a == s.actor_id and b == ts
        ]
        j = pose_at[ts]
        # scipy's quaternions are (x, y, z, w).
        r_pose = Rotation.from_quat([poses[k][j] for k in ("qx", "qy", "qz", "qw")])
        r_box = Rotation.from_quat([ann[k][row] for k in ("qx", "qy", "qz", "qw")])
        p = r_pose.apply([ann["tx_m"][row], ann["ty_m"][row], ann["tz_m"][row]])
        p += [poses["tx_m"][j], poses["ty_m"][j], poses["tz_m"][j]]
        np.testing.assert_allclose(s.position, p[:2], atol=1e-9)
        x_axis = (r_pose * r_box).apply([1.0, 0.0, 0.0])
        heading = math.atan2(x_axis[1], x_axis[0])
        assert math.remainder(s.history.heading[-1] - heading, math.tau) == pytest.approx(
            0, abs=1e-9
        )
        checked += 1
        if checked == 5:
            break
    assert checked == 5


def test_av2_ego_track_is_the_pose(av2, shared_data):
    scenarios, _ = av2
    log = shared_data / "av2/sensor/val" / LOG_LEFT
    ann = pf.read_table(log / "annotations.feather", columns=["timestamp_ns"]).to_pydict()
    poses = pf.read_table(log / "city_SE3_egovehicle.feather").to_pydict()
    sweeps = np.unique(ann["timestamp_ns"])
    pose_at = {ts: i for i, ts in enumerate(poses["timestamp_ns"])}
    s = next(s for s in scenarios if s.scenario_id.startswith(LOG_LEFT) and s.actor_id == "ego")
    frame = int(s.scenario_id.split("@")[1])
    rows = [pose_at[t] for t in sweeps[frame - 20 : frame + 1]]
    np.testing.assert_allclose(
        s.history.xy, np.c_[np.array(poses["tx_m"])[rows], np.array(poses["ty_m"])[rows]]
    )
    # Speed against plain finite differences of the poses (central, 0.2 s), to 5 %.
    xy = s.history.xy
    fd = np.hypot(*(xy[2:] - xy[:-2]).T) / 0.2
    np.testing.assert_allclose(s.history.speed[1:-1], fd, rtol=0.05, atol=0.05)


def test_loading_one_folder_or_one_file_gives_the_same_scenarios(av2, shared_data):
    scenarios, _ = av2
    folder = shared_data / "av2/forecasting_scenarios" / FORECAST
    one, report = load_av2(folder)
    also, _ = load_av2(folder / f"scenario_{FORECAST}.parquet")
    assert [s.key for s in one] == [s.key for s in also]
    assert {s.key for s in one} == {s.key for s in scenarios if s.scenario_id.startswith(FORECAST)}
    assert report.kept == len(one) == 9
    log, _ = load_av2(shared_data / "av2/sensor/val" / LOG_LEFT, window_stride=20)
    assert 0 < len(log) < 124  # a coarser stride, fewer windows


def test_av2_maps(shared_data):
    # Sensor maps have no centerline: the averaged boundaries lie midway between them.
    for path in sorted((shared_data / "av2").glob("sensor*/**/log_map_archive_*.json")):
        lanes = read_av2_map(path)
        raw = json.loads(path.read_text())["lane_segments"]
        errors = []
        for lane, line in lanes.centerlines.items():
            seg = raw[lane]
            left = shapely.LineString([(p["x"], p["y"]) for p in seg["left_lane_boundary"]])
            right = shapely.LineString([(p["x"], p["y"]) for p in seg["right_lane_boundary"]])
            pts = shapely.points(line[1:-1] if len(line) > 2 else line)
            errors.append(
                np.median(np.abs(shapely.distance(left, pts) - shapely.distance(right, pts)))
            )
            assert np.hypot(*np.diff(line, axis=0).T).max() <= 1.0 + 1e-9  # resampled ~1 m
        assert np.median(errors) < 0.05 and np.percentile(errors, 90) < 0.2
        assert all(s in lanes.centerlines for v in lanes.successors.values() for s in v)
    # Forecasting maps carry an explicit centerline, taken as it is; bike lanes are left out.
    path = shared_data / "av2/forecasting_scenarios" / FORECAST / f"log_map_archive_{FORECAST}.json"
    lanes = read_av2_map(path)
    raw = json.loads(path.read_text())["lane_segments"]
    for lane, line in lanes.centerlines.items():
        np.testing.assert_array_equal(line, [(p["x"], p["y"]) for p in raw[lane]["centerline"]])
    assert {raw[k]["lane_type"] for k in lanes.centerlines} <= {"VEHICLE", "BUS"}
    assert len(lanes.centerlines) < len(raw)


def test_scenarios_round_trip_through_the_file_format(av2, tmp_path):
    scenarios, _ = av2
    some = scenarios[::40]
    back = load_scenarios(save_scenarios(tmp_path / "s.npz", some))
    for a, b in zip(some, back, strict=True):
        assert a.key == b.key and a.goal_index == b.goal_index and a.maneuver == b.maneuver
        np.testing.assert_array_equal(a.history.yaw_rate, b.history.yaw_rate)
        np.testing.assert_array_equal(a.candidates[a.goal_index], b.candidates[b.goal_index])
        assert set(a.lanes.centerlines) == set(b.lanes.centerlines)


# ---------------------------------------------------------------------------------------------
# INTERACTION format on the fixture
# ---------------------------------------------------------------------------------------------


def test_interaction_fixture(interaction):
    scenarios, report = interaction
    # README: two cars on straight lanes. Car 1 has 100 frames (10 s): windows at t0 = frame 40
    # and 30; car 2 has 70 frames (6.9 s), too short for 2 s + 6 s.
    assert sorted(s.key for s in scenarios) == [
        f"{SCENE}:vehicle_tracks_000@30/1",
        f"{SCENE}:vehicle_tracks_000@40/1",
    ]
    assert report.tracks == 2 and report.kept_tracks == 1
    assert [(k.actor_id, k.reason) for k in report.skipped] == [("2", "too short")]
    assert "70 samples" in report.skipped[0].detail
    for s in scenarios:
        assert s.source == "interaction" and s.maneuver == "straight"
        assert len(s.candidates) == 1  # lanelet 20 to its end (a dead end of the map)
        assert mean_distance(s.candidates[0], s.future) < 1e-5
        np.testing.assert_allclose(s.history.speed, 10.0)
        np.testing.assert_allclose(s.history.acceleration, 0.0, atol=1e-9)
        np.testing.assert_allclose(s.history.yaw_rate, 0.0, atol=1e-9)
        assert (s.history.length, s.history.width) == (4.0, 1.8)
        assert set(s.lanes.centerlines) == {"20", "21"}


def test_interaction_stride_and_explicit_files(shared_data, interaction):
    root = shared_data / "interaction_format"
    every, _ = load_interaction(root, window_stride=1)
    assert [int(s.scenario_id.split("@")[1]) for s in every] == list(range(21, 41))
    csv = root / "recorded_trackfiles" / SCENE / "vehicle_tracks_000.csv"
    for explicit in (
        load_interaction(csv, map_path=root / "maps" / f"{SCENE}.osm")[0],
        load_interaction(csv)[0],  # the map is found from the layout
        load_interaction(csv.parent)[0],
    ):
        assert [s.key for s in explicit] == [s.key for s in interaction[0]]


def test_lanelet2_map(shared_data):
    lanes = read_lanelet2_map(shared_data / "interaction_format/maps" / f"{SCENE}.osm")
    # One-way lanelets: 20 runs east along y = 2.5, 21 west along y = 5.5 (projected at (0, 0)).
    np.testing.assert_allclose(lanes.centerlines["20"][[0, -1]], [[1, 2.5], [101, 2.5]], atol=1e-5)
    np.testing.assert_allclose(lanes.centerlines["21"][[0, -1]], [[101, 5.5], [1, 5.5]], atol=1e-5)
    assert dict(lanes.successors) == {"20": [], "21": []}


def _fixture_rows(shared_data: Path) -> dict[str, list]:
    csv = shared_data / "interaction_format/recorded_trackfiles" / SCENE / "vehicle_tracks_000.csv"
    return pacsv.read_csv(csv).to_pydict()


def _write_dataset(tmp_path: Path, shared_data: Path, rows: dict[str, list]) -> Path:
    root = tmp_path / "interaction"
    (root / "maps").mkdir(parents=True)
    shutil.copy(shared_data / "interaction_format/maps" / f"{SCENE}.osm", root / "maps")
    folder = root / "recorded_trackfiles" / SCENE
    folder.mkdir(parents=True)
    if not any(rows.values()):  # header only
        (folder / "vehicle_tracks_000.csv").write_text(",".join(rows) + "\n")
    else:
        pacsv.write_csv(pa.table(rows), folder / "vehicle_tracks_000.csv")
    return root


def test_interaction_second_car_on_the_opposite_lane(tmp_path, shared_data):
    rows = _fixture_rows(shared_data)
    car2 = [i for i, t in enumerate(rows["track_id"]) if t == 2]
    extra = {k: [v[i] for i in car2] for k, v in rows.items()}
    # Car 2 drives west from x = 100 at 10 m/s; give it 30 more frames before its first one.
    n = 30
    pre = {k: [v[0]] * n for k, v in extra.items()}
    pre["frame_id"] = [extra["frame_id"][0] - n + i for i in range(n)]
    pre["timestamp_ms"] = [f * 100 for f in pre["frame_id"]]
    x0 = extra["x"][0]
    pre["x"] = [x0 + (n - i) * 1.0 for i in range(n)]
    for k in rows:
        rows[k] = rows[k] + pre[k]
    scenarios, report = load_interaction(_write_dataset(tmp_path, shared_data, rows))
    two = [s for s in scenarios if s.actor_id == "2"]
    assert len(two) == 2 and report.kept_tracks == 2
    for s in two:
        assert abs(math.remainder(s.history.heading[-1] - math.pi, math.tau)) < 1e-3
        (c,) = s.candidates
        assert c[-1, 0] == pytest.approx(1.0, abs=1e-5)  # along lanelet 21, westwards
        assert mean_distance(c, s.future) < 1e-5


# ---------------------------------------------------------------------------------------------
# Bad INTERACTION files
# ---------------------------------------------------------------------------------------------


def _bad_rows(shared_data: Path, change: str) -> dict[str, list]:
    rows = _fixture_rows(shared_data)
    if change == "missing":
        del rows["psi_rad"]
    elif change == "empty":
        rows = {k: [] for k in rows}
    elif change == "seconds":
        rows["timestamp_ms"] = [t / 1000 for t in rows["timestamp_ms"]]
    elif change == "centimetres":
        rows["x"] = [x * 100 for x in rows["x"]]
        rows["y"] = [y * 100 for y in rows["y"]]
    elif change == "kmh":
        rows["vx"] = [v * 3.6 for v in rows["vx"]]
    elif change == "degrees":
        rows["psi_rad"] = [math.degrees(p) for p in rows["psi_rad"]]
    elif change == "text":
        rows["x"] = [str(x) for x in rows["x"]]
        rows["x"][3] = "east"
    return rows


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ("missing", r"vehicle_tracks_000\.csv: missing column\(s\) 'psi_rad'"),
        ("empty", r"vehicle_tracks_000\.csv: has no rows \(empty tracks\)"),
        ("seconds", r"vehicle_tracks_000\.csv: field 'timestamp_ms'.*expected 100 ms"),
        ("centimetres", r"vehicle_tracks_000\.csv: field 'x/y'.*must be in metres"),
        ("kmh", r"vehicle_tracks_000\.csv: field 'vx/vy'.*3\.6 ×"),
        ("degrees", r"vehicle_tracks_000\.csv: column 'psi_rad'.*radians"),
        ("text", r"vehicle_tracks_000\.csv: column 'x' is not numeric"),
    ],
)
def test_bad_interaction_tracks(tmp_path, shared_data, change, message):
    root = _write_dataset(tmp_path, shared_data, _bad_rows(shared_data, change))
    with pytest.raises(InputError, match=message):
        load_interaction(root)


def test_bad_interaction_maps(tmp_path, shared_data):
    root = _write_dataset(tmp_path, shared_data, _fixture_rows(shared_data))
    osm = root / "maps" / f"{SCENE}.osm"
    osm.write_text('<?xml version="1.0"?>\n<osm version="0.6" generator="lanelet2"></osm>\n')
    with pytest.raises(InputError, match=rf"{SCENE}\.osm: has no lanelet a vehicle may drive"):
        load_interaction(root)
    osm.write_text("not xml")
    with pytest.raises(InputError, match=rf"{SCENE}\.osm: cannot be read as a lanelet2 OSM map"):
        load_interaction(root)
    osm.unlink()
    with pytest.raises(InputError, match="no lanelet2 map found for scene"):
        load_interaction(root)
    with pytest.raises(InputError, match="does not exist"):
        load_interaction(tmp_path / "nowhere")
    (tmp_path / "void").mkdir()
    with pytest.raises(InputError, match="no INTERACTION track file"):
        load_interaction(tmp_path / "void")


# ---------------------------------------------------------------------------------------------
# Bad Argoverse 2 files
# ---------------------------------------------------------------------------------------------


def _forecast_copy(tmp_path: Path, shared_data: Path, table: pa.Table | None = None) -> Path:
    src = shared_data / "av2/forecasting_scenarios" / FORECAST
    dst = tmp_path / "fc" / FORECAST
    dst.mkdir(parents=True)
    shutil.copy(src / f"log_map_archive_{FORECAST}.json", dst)
    if table is None:
        table = pq.read_table(src / f"scenario_{FORECAST}.parquet")
    pq.write_table(table, dst / f"scenario_{FORECAST}.parquet")
    return dst


def test_bad_av2_forecasting_files(tmp_path, shared_data):
    src = shared_data / "av2/forecasting_scenarios" / FORECAST / f"scenario_{FORECAST}.parquet"
    table = pq.read_table(src)
    name = rf"scenario_{FORECAST}\.parquet"
    folder = _forecast_copy(tmp_path / "a", shared_data, table.drop_columns(["heading"]))
    with pytest.raises(InputError, match=rf"{name}: missing column\(s\) 'heading'"):
        load_av2(folder)
    folder = _forecast_copy(tmp_path / "b", shared_data, table.slice(0, 0))
    with pytest.raises(InputError, match=rf"{name}: has no rows"):
        load_av2(folder)
    mm = table.set_column(
        table.schema.get_field_index("position_x"),
        "position_x",
        pa.array(np.asarray(table["position_x"]) * 1000.0),
    )
    mm = mm.set_column(
        mm.schema.get_field_index("position_y"),
        "position_y",
        pa.array(np.asarray(mm["position_y"]) * 1000.0),
    )
    folder = _forecast_copy(tmp_path / "c", shared_data, mm)
    with pytest.raises(InputError, match=rf"{name}: field 'position_x/position_y'.*metres"):
        load_av2(folder)
    slow = table.set_column(
        table.schema.get_field_index("end_timestamp"),
        "end_timestamp",
        pa.array(
            np.asarray(table["start_timestamp"])
            + 2 * (np.asarray(table["end_timestamp"]) - np.asarray(table["start_timestamp"]))
        ),
    )
    folder = _forecast_copy(tmp_path / "d", shared_data, slow)
    with pytest.raises(InputError, match=rf"{name}: field 'start_timestamp/end_timestamp'.*200 ms"):
        load_av2(folder)


def test_bad_av2_maps(tmp_path, shared_data):
    folder = _forecast_copy(tmp_path, shared_data)
    path = folder / f"log_map_archive_{FORECAST}.json"
    data = json.loads(path.read_text())
    name = rf"log_map_archive_{FORECAST}\.json"
    path.write_text(json.dumps({"drivable_areas": {}}))
    with pytest.raises(InputError, match=rf"{name}: missing field 'lane_segments'"):
        load_av2(folder)
    path.write_text(json.dumps({"lane_segments": {}}))
    with pytest.raises(InputError, match=rf"{name}: field 'lane_segments' has no lane of type"):
        load_av2(folder)
    seg = next(v for v in data["lane_segments"].values() if v["lane_type"] == "VEHICLE")
    del seg["centerline"], seg["right_lane_boundary"]
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match=rf"{name}: lane_segments\[{seg['id']}\]: missing field"):
        load_av2(folder)
    path.write_text("{not json")
    with pytest.raises(InputError, match=rf"{name}: cannot be read as JSON"):
        load_av2(folder)
    path.unlink()
    with pytest.raises(InputError, match="no map"):
        load_av2(folder)


def _sensor_copy(tmp_path: Path, shared_data: Path, ann: pa.Table, poses: pa.Table) -> Path:
    src = shared_data / "av2/sensor/val" / LOG_LEFT
    dst = tmp_path / "logs" / LOG_LEFT
    shutil.copytree(src / "map", dst / "map")
    pf.write_feather(ann, dst / "annotations.feather")
    pf.write_feather(poses, dst / "city_SE3_egovehicle.feather")
    return dst


def test_bad_av2_sensor_logs(tmp_path, shared_data):
    src = shared_data / "av2/sensor/val" / LOG_LEFT
    ann = pf.read_table(src / "annotations.feather")
    poses = pf.read_table(src / "city_SE3_egovehicle.feather")
    folder = _sensor_copy(tmp_path / "a", shared_data, ann.drop_columns(["qw"]), poses)
    with pytest.raises(InputError, match=r"annotations\.feather: missing column\(s\) 'qw'"):
        load_av2(folder)
    sweeps = np.unique(np.asarray(ann["timestamp_ns"]))
    keep = pa.array(~np.isin(np.asarray(poses["timestamp_ns"]), sweeps[10:11]))
    folder = _sensor_copy(tmp_path / "b", shared_data, ann, poses.filter(keep))
    with pytest.raises(InputError, match=rf"city_SE3_egovehicle\.feather: .*{sweeps[10]}"):
        load_av2(folder)
    half = pa.array(np.isin(np.asarray(ann["timestamp_ns"]), sweeps[::2]))
    folder = _sensor_copy(tmp_path / "c", shared_data, ann.filter(half), poses)
    with pytest.raises(
        InputError, match=r"annotations\.feather: field 'timestamp_ns'.*(199|200)\.?\d* ms"
    ):
        load_av2(folder)
    cols = {c: np.asarray(ann[c]) for c in ("tx_m", "ty_m")}
    mm = ann
    for c, v in cols.items():
        mm = mm.set_column(mm.schema.get_field_index(c), c, pa.array(v * 1000.0))
    folder = _sensor_copy(tmp_path / "d", shared_data, mm, poses)
    with pytest.raises(InputError, match=r"annotations\.feather: field 'tx_m/ty_m'.*metres"):
        load_av2(folder)
    (tmp_path / "void").mkdir()
    with pytest.raises(InputError, match="no Argoverse 2 data"):
        load_av2(tmp_path / "void")
    with pytest.raises(InputError, match="does not exist"):
        load_av2(tmp_path / "nowhere")


# ---------------------------------------------------------------------------------------------
# Windowing rules on hand-made tracks
# ---------------------------------------------------------------------------------------------


def _straight_lane() -> LaneGraph:
    return LaneGraph({"l": np.array([[-100.0, 0.0], [1000.0, 0.0]])})


def _track(n: int, speed: float, *, y: float = 0.0, vehicle: bool = True, name: str = "t") -> Track:
    x = speed * 0.1 * np.arange(n)
    return Track(
        actor_id=name,
        type="vehicle" if vehicle else "pedestrian",
        is_vehicle=vehicle,
        frames=np.arange(n) + 1000,
        xy=np.c_[x, np.full(n, y)],
        heading=np.zeros(n),
    )


def test_windows_and_skip_reasons():
    report = SkipReport()
    tracks = [
        _track(100, 10.0, name="moving"),
        _track(80, 10.0, name="short"),
        _track(100, 1.0, name="slow"),  # 8 m in 8 s
        _track(100, 10.0, y=20.0, name="beside"),  # 20 m from the only lane
        _track(100, 10.0, vehicle=False, name="walker"),
    ]
    out = build_scenarios(
        tracks, _straight_lane(), source="test", scenario_prefix="x", origin="mem", report=report
    )
    # t0 anchored at the end: index 99 − 60 = 39, then 29 (19 < 20 has no 2 s history).
    assert [s.key for s in out] == ["x@1029/moving", "x@1039/moving"]
    np.testing.assert_array_equal(out[1].future, tracks[0].xy[40:100])
    np.testing.assert_array_equal(out[1].history.xy, tracks[0].xy[19:40])
    reasons = {(k.actor_id, k.reason) for k in report.skipped}
    assert reasons == {
        ("short", "too short"),
        ("slow", "stationary"),
        ("beside", "off the map"),
        ("walker", "not a vehicle"),
    }
    assert report.counts() == {
        "too short": 1,
        "stationary": 2,
        "off the map": 2,
        "not a vehicle": 1,
    }
    assert (report.tracks, report.moving_tracks, report.kept_tracks, report.kept) == (5, 2, 1, 2)
    assert "2 scenarios from 1 of 5 tracks" in str(report)
    merged = SkipReport().merge(report).merge(report)
    assert merged.kept == 4 and merged.counts()["stationary"] == 4
    with pytest.raises(InputError, match="reason"):
        report.add("mem", "t", "bored")
    with pytest.raises(InputError, match="window_stride"):
        build_scenarios(
            tracks,
            _straight_lane(),
            source="t",
            scenario_prefix="x",
            origin="m",
            report=report,
            stride=0,
        )


def test_history_only_estimates_do_not_see_the_future():
    a = _track(100, 10.0, name="a")
    xy = a.xy.copy()
    xy[40:, 1] += np.linspace(0, 3, 60) ** 2  # swerves after t0 = 39
    b = Track("a", "vehicle", True, a.frames, xy, np.zeros(100))
    r1, r2 = SkipReport(), SkipReport()
    s1 = build_scenarios(
        [a],
        _straight_lane(),
        source="t",
        scenario_prefix="x",
        origin="m",
        report=r1,
        max_distance=50,
    )
    s2 = build_scenarios(
        [b],
        _straight_lane(),
        source="t",
        scenario_prefix="x",
        origin="m",
        report=r2,
        max_distance=50,
    )
    h1, h2 = s1[-1].history, s2[-1].history
    for name in ("xy", "heading", "speed", "acceleration", "yaw_rate"):
        np.testing.assert_array_equal(getattr(h1, name), getattr(h2, name))


@settings(max_examples=25, deadline=None)
@given(st.floats(2.0, 20.0), st.floats(0.05, 0.5), st.floats(-np.pi, np.pi))
def test_kinematics_on_a_circle(speed, turn_rate, start):
    t = np.arange(21) * 0.1
    radius = speed / turn_rate
    ang = start + turn_rate * t
    xy = np.c_[radius * np.sin(ang), -radius * np.cos(ang)]  # counterclockwise, heading = ang
    heading, v, acc, yaw = estimate_kinematics(xy)
    np.testing.assert_allclose(v, speed, rtol=3e-3)
    np.testing.assert_allclose(acc, 0.0, atol=0.01 * speed)
    np.testing.assert_allclose(yaw[-1], turn_rate, rtol=0.02)
    err = np.array([math.remainder(h - a, math.tau) for h, a in zip(heading, ang, strict=True)])
    np.testing.assert_allclose(err, 0.0, atol=3e-3)
    # Given headings and velocities take precedence.
    vel = speed * np.c_[np.cos(ang), np.sin(ang)]
    h2, v2, a2, _ = estimate_kinematics(xy, np.full(21, 0.3), vel)
    np.testing.assert_allclose(h2, 0.3)
    np.testing.assert_allclose(v2, speed)
    np.testing.assert_allclose(a2, 0.0, atol=1e-9)


def test_kinematics_exact_for_constant_acceleration():
    t = np.arange(21) * 0.1
    x = 3.0 * t + 0.5 * 1.5 * t**2
    h, v, a, w = estimate_kinematics(np.c_[x, np.zeros(21)])
    np.testing.assert_allclose(v, 3.0 + 1.5 * t, atol=1e-9)
    np.testing.assert_allclose(a, 1.5, atol=1e-9)
    np.testing.assert_allclose(h, 0.0)
    np.testing.assert_allclose(w, 0.0)


def test_shared_data_can_be_moved_by_the_environment(monkeypatch, tmp_path):
    from tests.compare.conftest import REPO, shared_data_path

    monkeypatch.setenv("US_SHARED_DATA", str(tmp_path))
    assert shared_data_path() == tmp_path
    monkeypatch.delenv("US_SHARED_DATA")
    assert shared_data_path() == REPO / ".." / "shared" / "data"

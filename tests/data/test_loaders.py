"""Loaders, import and storage: round trips and every malformed-file case."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from exohil.cli import app
from exohil.data import Dataset, Trial, Wearer
from exohil.data.importer import import_manifest
from exohil.data.loaders import load_recording, read_recording
from exohil.errors import (
    DataError,
    EmptyFileError,
    FormatError,
    MissingColumnError,
    NaNRunError,
    TimeAxisError,
    UnitError,
    UnknownTaskError,
)

FS = 100.0


def gait_deg(t):
    """A smooth gait-like hip and knee pattern (deg), 1 Hz."""
    hip = 10 + 25 * np.cos(2 * np.pi * t)
    knee = 30 - 28 * np.cos(2 * np.pi * t + 0.6) + 8 * np.sin(4 * np.pi * t)
    return hip, knee


def write_csv(path, t, cols: dict, header=None, fmt="{:.6f}"):
    names = list(cols)
    with open(path, "w") as f:
        f.write((header or ",".join(["time"] + names)) + "\n")
        for k in range(t.size):
            f.write(",".join([fmt.format(t[k])] + [fmt.format(cols[n][k]) for n in names])
                    + "\n")


def write_mot(path, t, cols: dict, in_degrees=True):
    names = list(cols)
    with open(path, "w") as f:
        f.write(f"trial\nversion=1\nnRows={t.size}\nnColumns={len(names) + 1}\n"
                f"inDegrees={'yes' if in_degrees else 'no'}\nendheader\n")
        f.write("\t".join(["time"] + names) + "\n")
        for k in range(t.size):
            f.write("\t".join([f"{t[k]:.6f}"] + [f"{cols[n][k]:.8f}" for n in names]) + "\n")


@pytest.fixture
def t():
    return np.arange(0, 3.0, 1 / FS)


def test_csv_round_trip_degrees(tmp_path, t):
    hip, knee = gait_deg(t)
    write_csv(tmp_path / "a.csv", t, {"hip_l": hip, "knee_l": knee})
    rec = load_recording(tmp_path / "a.csv")
    assert rec.joints == ("hip_l", "knee_l")
    np.testing.assert_allclose(rec.angles(), np.radians(np.c_[hip, knee]), atol=1e-7)
    np.testing.assert_allclose(rec.time_s, t, atol=1e-9)


def test_csv_radians_flag(tmp_path, t):
    hip, knee = gait_deg(t)
    write_csv(tmp_path / "a.csv", t, {"hip_r": np.radians(hip), "knee_r": np.radians(knee)})
    rec = load_recording(tmp_path / "a.csv", radians=True)
    np.testing.assert_allclose(rec.angles(), np.radians(np.c_[hip, knee]), atol=1e-6)


def test_mot_opensim_names_and_knee_sign(tmp_path, t):
    hip, knee = gait_deg(t)
    # gait2392 convention: knee flexion negative
    write_mot(tmp_path / "a.mot", t, {"hip_flexion_r": hip, "knee_angle_r": -knee,
                                      "pelvis_tx": 0.01 * t})
    rec = load_recording(tmp_path / "a.mot")
    assert rec.joints == ("hip_r", "knee_r") and rec.knee_flipped == ("knee_r",)
    np.testing.assert_allclose(rec.angles(), np.radians(np.c_[hip, knee]), atol=1e-7)
    np.testing.assert_allclose(rec.columns["pelvis_tx"], 0.01 * t, atol=1e-7)  # not an angle
    # forcing the sign keeps the file's sign
    rec2 = load_recording(tmp_path / "a.mot", knee_sign=1)
    assert rec2.knee_flipped == ()
    np.testing.assert_allclose(rec2.angles()[:, 1], -np.radians(knee), atol=1e-7)


def test_sto_in_radians(tmp_path, t):
    hip, knee = gait_deg(t)
    write_mot(tmp_path / "a.sto", t, {"hip_flexion_l": np.radians(hip),
                                      "knee_angle_l": np.radians(knee)}, in_degrees=False)
    tt, cols = read_recording(tmp_path / "a.sto")
    np.testing.assert_allclose(cols["knee_l"], np.radians(knee), atol=1e-7)
    np.testing.assert_allclose(cols["knee_angle_l"], np.radians(knee), atol=1e-7)


def test_short_nan_gap_interpolated_long_run_refused(tmp_path, t):
    hip, knee = gait_deg(t)
    k2 = knee.copy()
    k2[50:53] = np.nan  # 30 ms: bridged
    write_csv(tmp_path / "a.csv", t, {"hip_l": hip, "knee_l": k2})
    rec = load_recording(tmp_path / "a.csv")
    np.testing.assert_allclose(np.degrees(rec.angles()[50:53, 1]), knee[50:53], atol=0.5)
    k3 = knee.copy()
    k3[100:140] = np.nan  # 0.4 s: refused
    write_csv(tmp_path / "b.csv", t, {"hip_l": hip, "knee_l": k3})
    with pytest.raises(NaNRunError) as e:
        load_recording(tmp_path / "b.csv")
    assert "b.csv" in str(e.value) and "knee_l" in str(e.value) and "line 102" in str(e.value)


@pytest.mark.parametrize("case,exc,needle", [
    ("nonmono", TimeAxisError, "non-monotonic"),
    ("dup", TimeAxisError, "duplicated"),
    ("notime", MissingColumnError, "time"),
    ("nojoint", MissingColumnError, "joint"),
    ("deg_as_rad", UnitError, "--radians"),
    ("rad_as_deg", UnitError, "radians"),
    ("empty", EmptyFileError, "empty"),
    ("header_only", EmptyFileError, "no data rows"),
    ("truncated", FormatError, "truncated"),
    ("text", FormatError, "non-numeric"),
])
def test_malformed_csv(tmp_path, t, case, exc, needle):
    hip, knee = gait_deg(t)
    p = tmp_path / f"{case}.csv"
    radians = False
    if case == "nonmono":
        tt = t.copy()
        tt[10], tt[11] = tt[11], tt[10]
        write_csv(p, tt, {"hip_l": hip, "knee_l": knee})
    elif case == "dup":
        tt = t.copy()
        tt[11] = tt[10]
        write_csv(p, tt, {"hip_l": hip, "knee_l": knee})
    elif case == "notime":
        write_csv(p, t, {"hip_l": hip, "knee_l": knee}, header="stamp,hip_l,knee_l")
    elif case == "nojoint":
        write_csv(p, t, {"hips": hip, "kne": knee})
    elif case == "deg_as_rad":
        write_csv(p, t, {"hip_l": hip, "knee_l": knee})
        radians = True
    elif case == "rad_as_deg":
        write_csv(p, t, {"hip_l": np.radians(hip), "knee_l": np.radians(knee)})
    elif case == "empty":
        p.write_text("")
    elif case == "header_only":
        p.write_text("time,hip_l,knee_l\n")
    elif case == "truncated":
        write_csv(p, t, {"hip_l": hip, "knee_l": knee})
        text = p.read_text()
        p.write_text(text[: len(text) // 2].rsplit(",", 1)[0] + "\n")
    elif case == "text":
        write_csv(p, t, {"hip_l": hip, "knee_l": knee})
        lines = p.read_text().splitlines()
        lines[5] = "0.04,abc,3"
        p.write_text("\n".join(lines) + "\n")
    with pytest.raises(exc) as e:
        load_recording(p, radians=radians)
    msg = str(e.value)
    assert needle in msg and p.name in msg
    if case in ("nonmono", "dup"):
        assert "line 13" in msg  # the header is line 1, sample k is line k + 2


def test_one_flat_joint_is_accepted(tmp_path, t):
    hip, knee = gait_deg(t)
    write_csv(tmp_path / "a.csv", t, {"hip_l": 0 * hip + 5.0, "knee_l": knee})
    rec = load_recording(tmp_path / "a.csv")
    np.testing.assert_allclose(rec.angles()[:, 0], np.radians(5.0))


def test_mot_without_endheader(tmp_path):
    p = tmp_path / "x.mot"
    p.write_text("time\tknee_angle_r\n0\t1\n")
    with pytest.raises(FormatError, match="endheader"):
        load_recording(p)


def test_unknown_suffix(tmp_path):
    p = tmp_path / "x.c3d"
    p.write_bytes(b"\0")
    with pytest.raises(FormatError, match="unknown recording type"):
        load_recording(p)


def _manifest(tmp_path, t, rows, header="file,wearer,task,trial,height_m,mass_kg,age_y,sex"):
    hip, knee = gait_deg(t)
    write_mot(tmp_path / "w.mot", t, {"hip_flexion_l": hip, "knee_angle_l": -knee,
                                      "hip_flexion_r": np.roll(hip, 50),
                                      "knee_angle_r": -np.roll(knee, 50)})
    write_csv(tmp_path / "s.csv", t, {"hip_l": hip, "knee_l": knee})
    (tmp_path / "m.csv").write_text(header + "\n" + "\n".join(rows) + "\n")
    return tmp_path / "m.csv"


def test_import_manifest_and_storage_round_trip(tmp_path, t):
    m = _manifest(tmp_path, t, ["w.mot,s01,walking,0,1.78,72,25,M",
                                "s.csv,s01,sit_to_stand,0,,,,",
                                "s.csv,s02,walking,0,1.60,55,30,F"])
    ds = import_manifest(m)
    assert ds.wearer_ids == ["s01", "s02"] and len(ds) == 3
    assert ds.wearer("s01").mass_kg == 72 and ds.wearer("s01").sex == "M"
    tr = ds.require("s01", "walking")[0]
    assert tr.joints == ("hip_l", "knee_l", "hip_r", "knee_r")
    assert np.median(tr.angles_rad[:, 1]) > 0.2  # knee flipped to flexion positive
    ds.save(tmp_path / "d.h5")
    back = Dataset.load(tmp_path / "d.h5")
    assert back.wearer_ids == ds.wearer_ids
    for a, b in zip(ds.trials, back.trials, strict=True):
        assert a.key == b.key and a.joints == b.joints
        np.testing.assert_array_equal(a.angles_rad, b.angles_rad)
        np.testing.assert_array_equal(a.time_s, b.time_s)
    # same content, same bytes
    ds.save(tmp_path / "e.h5")
    assert (tmp_path / "d.h5").read_bytes() == (tmp_path / "e.h5").read_bytes()


@pytest.mark.parametrize("rows,header,exc,needle", [
    (["w.mot,s01,running,0,,,,"], None, UnknownTaskError, "running"),
    (["w.mot,s01,walking,0,,,,"], "file,subject,task,trial", MissingColumnError, "wearer"),
    (["nope.mot,s01,walking,0,,,,"], None, DataError, "not found"),
    (["w.mot,s01,walking,0,1.7,,,", "s.csv,s01,squat,0,1.9,,,"], None, DataError,
     "conflicting"),
    (["w.mot,s01,walking,x,,,,"], None, DataError, "trial"),
    (["w.mot,s01,walking,0,,,,", "s.csv,s01,walking,0,,,,"], None, DataError, "repeats"),
    ([], None, EmptyFileError, "no rows"),
])
def test_manifest_errors(tmp_path, t, rows, header, exc, needle):
    kw = {} if header is None else {"header": header}
    m = _manifest(tmp_path, t, rows, **kw)
    with pytest.raises(exc) as e:
        import_manifest(m)
    assert needle in str(e.value) and "m.csv" in str(e.value)


def test_failed_save_leaves_nothing(tmp_path):
    ds = Dataset([Wearer("a")], [Trial("a", "walking", 0, [0, 1], np.zeros((2, 4)))])
    ds.save(tmp_path / "d.h5")
    before = (tmp_path / "d.h5").read_bytes()

    class Boom(Dataset):
        @property
        def trials(self):
            raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        Boom([Wearer("a")], []).save(tmp_path / "d.h5")
    assert (tmp_path / "d.h5").read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.h5"]


def test_truncated_dataset_file(tmp_path):
    ds = Dataset([Wearer("a")], [Trial("a", "walking", 0, [0, 1], np.zeros((2, 4)))])
    ds.save(tmp_path / "d.h5")
    data = (tmp_path / "d.h5").read_bytes()
    (tmp_path / "t.h5").write_bytes(data[: len(data) // 3])
    with pytest.raises(FormatError, match="t.h5"):
        Dataset.load(tmp_path / "t.h5")
    (tmp_path / "z.h5").write_bytes(b"")
    with pytest.raises(EmptyFileError):
        Dataset.load(tmp_path / "z.h5")


def test_cli_data_import(tmp_path, t):
    m = _manifest(tmp_path, t, ["w.mot,s01,walking,0,1.78,72,25,M"])
    res = CliRunner().invoke(app, ["data", "import", str(m), "--out", str(tmp_path / "o.h5"),
                                   "--json"])
    assert res.exit_code == 0, res.output
    assert Dataset.load(tmp_path / "o.h5").wearer_ids == ["s01"]
    bad = _manifest(tmp_path, t, ["w.mot,s01,jogging,0,,,,"])
    res = CliRunner().invoke(app, ["data", "import", str(bad), "--out", str(tmp_path / "p.h5")])
    assert res.exit_code == 2 and not (tmp_path / "p.h5").exists()


# --- LocoHub ---------------------------------------------------------------------------
def _locohub_table(phase_indexed: bool):
    pa = pytest.importorskip("pyarrow", reason="the 'parquet' extra (pyarrow) is not installed")
    rows = {k: [] for k in ("subject", "subject_metadata", "task", "task_id", "task_info",
                            "step", "phase_ipsi" if phase_indexed else "time_s",
                            "hip_flexion_angle_ipsi_rad", "knee_flexion_angle_ipsi_rad",
                            "hip_flexion_angle_contra_rad", "knee_flexion_angle_contra_rad")}
    truth = {}
    for subj in ("UM21_AB01", "UM21_AB02"):
        for task, tid in (("level_walking", "level_walking_normal"),
                          ("squats", "squats"), ("run", "run_fast")):
            for step in range(3):
                x = np.linspace(0, 100, 150)
                hip, knee = gait_deg(x / 100.0)
                hip = hip + step
                truth[(subj, task, step)] = np.radians(knee)
                for k in range(150):
                    rows["subject"].append(subj)
                    rows["subject_metadata"].append("age:25,sex:M,height_m:1.75,weight_kg:70")
                    rows["task"].append(task)
                    rows["task_id"].append(tid)
                    rows["task_info"].append("speed_m_s:1.2")
                    rows["step"].append(step)
                    if phase_indexed:
                        rows["phase_ipsi"].append(float(x[k]))
                    else:
                        rows["time_s"].append(step * 1.2 + k * 1.2 / 150)
                    rows["hip_flexion_angle_ipsi_rad"].append(float(np.radians(hip[k])))
                    rows["knee_flexion_angle_ipsi_rad"].append(float(np.radians(knee[k])))
                    rows["hip_flexion_angle_contra_rad"].append(float(np.radians(hip[k])))
                    rows["knee_flexion_angle_contra_rad"].append(float(np.radians(knee[k])))
    return pa.table(rows), truth


@pytest.mark.parametrize("phase_indexed", [True, False])
def test_locohub_fixture(tmp_path, phase_indexed):
    import pyarrow.parquet as pq

    from exohil.data.locohub import read_locohub

    table, truth = _locohub_table(phase_indexed)
    pq.write_table(table, tmp_path / "lh.parquet")
    ds = read_locohub(tmp_path / "lh.parquet")
    assert ds.wearer_ids == ["UM21_AB01", "UM21_AB02"]
    assert ds.tasks == ["walking", "squat"]  # run skipped
    assert ds.meta["skipped_task_ids"] == {"run": 2}
    assert ds.wearer("UM21_AB01").height_m == 1.75 and ds.wearer(0).mass_kg == 70
    tr = ds.require("UM21_AB01", "walking")[0]
    assert tr.joints == ("hip_l", "knee_l", "hip_r", "knee_r")
    assert tr.events["heel_strike_l"].size == 3
    np.testing.assert_allclose(tr.joint("knee_l")[:150], truth[("UM21_AB01",
                                                                "level_walking", 0)])
    sq = ds.require("UM21_AB02", "squat")[0]
    assert sq.events["onset"].size == 3 and sq.events["end"].size == 3
    res = CliRunner().invoke(app, ["data", "import", str(tmp_path / "lh.parquet"), "--out",
                                   str(tmp_path / "lh.h5"), "--json"])
    assert res.exit_code == 0, res.output
    assert len(Dataset.load(tmp_path / "lh.h5")) == len(ds)


def test_locohub_missing_columns(tmp_path):
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    from exohil.data.locohub import read_locohub

    pq.write_table(pa.table({"subject": ["a"], "task": ["level_walking"]}), tmp_path / "x.parquet")
    with pytest.raises(MissingColumnError, match="task_id"):
        read_locohub(tmp_path / "x.parquet")

"""`couchtrack simulate` as a user runs it: exit codes, messages, JSON shape, output files."""

import json
import subprocess
import sys

import pytest

from control_core.metrics import METRIC_KEYS


def couchtrack(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "server.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )


def test_json_has_the_contract_keys():
    proc = couchtrack("simulate", "--scenario", "paper-sinusoid", "--duration", "20", "--json")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    for key in (
        "scenario",
        "profile",
        "plant",
        "predictor",
        "controller",
        "latency_s",
        "duration_s",
        "wall_s",
        "realtime_factor",
        "axes",
        "zones",
    ):
        assert key in result
    assert set(result["axes"]) == {"long", "vert"}  # the axes that move, no others
    for metrics in result["axes"].values():
        assert set(METRIC_KEYS) <= set(metrics)
    assert result["duration_s"] == pytest.approx(20.0)
    assert result["zones"][0]["name"] == "normal-1"
    assert set(result["zones"][0]["axes"]["long"]) >= set(METRIC_KEYS)
    held = result["held_fraction"]["long"]
    assert set(held) == {"learning", "still", "prediction", "residual"}
    assert 0.05 < held["learning"] + held["still"] < 0.2  # the first ~2 s of 20 s
    assert result["compensating_fraction"] == pytest.approx(1.0 - sum(held.values()), abs=0.01)


@pytest.mark.parametrize("setting", ["0.4", "auto"])
def test_json_latency_is_the_compensated_seconds(setting):
    proc = couchtrack(
        "simulate", "--scenario", "paper-sinusoid", "--duration", "20", "--latency", setting,
        "--json",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    compensated = [axis["compensated_s"] for axis in result["latency"]["axes"].values()]
    assert isinstance(result["latency_s"], float)
    if setting == "auto":
        assert result["latency"]["mode"] == "auto"
        assert result["latency_s"] == pytest.approx(sum(compensated) / len(compensated))
        assert 0.3 <= result["latency_s"] <= 0.6
    else:
        assert result["latency"]["mode"] == "fixed"
        assert result["latency_s"] == 0.4 == pytest.approx(compensated[0])


def test_table_is_readable(tmp_path):
    proc = couchtrack("simulate", "--scenario", "paper-sinusoid", "--duration", "10")
    assert proc.returncode == 0, proc.stderr
    assert "RMSE" in proc.stdout and "normal-1" in proc.stdout and "Gating" in proc.stdout
    assert "held by the reliability rule" in proc.stdout and "learning" in proc.stdout


def test_out_dir_has_log_and_plots(tmp_path):
    out = tmp_path / "run"
    proc = couchtrack(
        "simulate", "--scenario", "paper-sinusoid", "--duration", "8", "--out", str(out), "--json"
    )
    assert proc.returncode == 0, proc.stderr
    header = (out / "log.csv").read_text().splitlines()[0].split(",")
    for col in ("t", "beam_on", "compensating"):
        assert col in header
    for axis in ("lat", "long", "vert"):
        for field in ("target_mm", "couch_mm", "predicted_mm", "error_mm", "u_v", "drive_v"):
            assert f"{axis}_{field}" in header
    rows = (out / "log.csv").read_text().splitlines()[1:]
    assert len(rows) == 400  # 8 s at 50 Hz
    hold = [row.split(",")[header.index("long_hold")] for row in rows]
    assert hold[0] == "1" and hold[-1] == "0"  # learning at the start, compensating at 8 s
    for png in ("tracking.png", "control.png"):
        data = (out / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    assert json.loads((out / "result.json").read_text())["duration_s"] == pytest.approx(8.0)


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ("t,long\n0,1\n0.1,x\n", ":3: long"),
        ("t,long\n0,1\n0,2\n", ":3: t"),
        ("t,long,tilt\n0,1,2\n", "tilt"),
        ("t,long\n0,nan\n", ":2: long"),
    ],
)
def test_bad_csv_exits_2_naming_line_and_field(tmp_path, content, needle):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    proc = couchtrack("simulate", "--trajectory", str(path))
    assert proc.returncode == 2
    assert "bad.csv" in proc.stderr and needle in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--latency", "-0.1"], "latency_s"),
        (["--latency", "0.02"], "latency_s"),
        (["--duration", "0"], "--duration"),
        (["--controller", "fuzzy"], "controller"),
        (["--profile", "no-such-couch"], "no-such-couch"),
        (["--extra-lag", "5"], "extra_lag_s"),
    ],
)
def test_impossible_options_exit_2(args, needle):
    proc = couchtrack("simulate", "--scenario", "paper-sinusoid", *args)
    assert proc.returncode == 2, proc.stdout
    assert needle in proc.stderr and "Traceback" not in proc.stderr


def test_bad_profile_value_names_the_key(tmp_path):
    from importlib import resources

    text = (resources.files("profiles") / "elekta-precise-clinical.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("fine_mm_per_v = 7.55", "fine_mm_per_v = -7.55"))
    proc = couchtrack("simulate", "--scenario", "paper-sinusoid", "--profile", str(bad))
    assert proc.returncode == 2
    assert "bad.toml" in proc.stderr and "axes.long.fine_mm_per_v" in proc.stderr


def test_unreadable_trajectory_exits_2(tmp_path):
    proc = couchtrack("simulate", "--trajectory", str(tmp_path / "missing.csv"))
    assert proc.returncode == 2 and "missing.csv" in proc.stderr

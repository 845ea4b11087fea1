"""``couchtrack make-trace``: the CSV it writes parses back to the trajectory, its header
makes the trace reproducible, overwriting needs --force, and bad options are named."""

import argparse
import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from control_core.signals.breathing import CORPUS, BreathingSpec, generate_breathing
from control_core.signals.csv_trajectory import parse_trajectory_csv
from control_core.signals.scenarios import SCENARIOS, builtin_scenario
from server.cli import BAD_INPUT
from server.make_trace_command import (
    POSITION_DECIMALS,
    add_make_trace_parser,
    run_make_trace_command,
)
from server.options import BadOption

TOLERANCE_MM = 0.5 * 10.0**-POSITION_DECIMALS + 1e-9


def _parser():
    parser = argparse.ArgumentParser(prog="couchtrack")
    add_make_trace_parser(parser.add_subparsers(dest="command", required=True))
    return parser


def make_trace(*argv):
    """Run the command as cli.py will: parse, then run."""
    return run_make_trace_command(_parser().parse_args(["make-trace", *map(str, argv)]))


def _header(text):
    """The ``# key: value`` comment lines as a dict (zones as a list)."""
    fields, zones = {}, []
    for line in text.splitlines():
        if not line.startswith("# ") or ": " not in line:
            continue
        key, value = line[2:].split(": ", 1)
        if key == "zone":
            name, t0, t1 = value.split()
            zones.append((name, float(t0), float(t1)))
        else:
            fields[key] = value
    return fields, zones


def _spec_from_json(text):
    values = json.loads(text)
    return BreathingSpec(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


def _assert_same_trajectory(parsed, expected):
    assert parsed.moving_axes == expected.moving_axes
    np.testing.assert_allclose(parsed.t_s, expected.t_s, atol=1e-9)
    np.testing.assert_array_equal(parsed.valid, expected.valid)
    seen = expected.valid  # the parser interpolates across invalid samples
    np.testing.assert_allclose(
        parsed.target_mm[seen], expected.target_mm[seen], atol=TOLERANCE_MM, rtol=0
    )


# ------------------------------------------------------------------ writing and parsing back


@pytest.mark.parametrize("name", ["breath-mixed", "breath-marker-loss", "breath-3d-loop"])
@pytest.mark.parametrize("rate", [50, 5, 30, 100])
def test_corpus_trace_parses_back_to_the_trajectory(tmp_path, name, rate):
    out = tmp_path / "trace.csv"
    assert make_trace("--corpus-trace", name, "--seed", 4, "--rate", rate, "--out", out) == 0
    text = out.read_text()
    ts = 1.0 / rate
    expected = generate_breathing(CORPUS[name], ts, 4, name)
    _assert_same_trajectory(parse_trajectory_csv(text, str(out), ts), expected)
    columns = next(line for line in text.splitlines() if not line.startswith("#"))
    assert columns == ",".join(["t", *expected.moving_axes, "valid"])


def test_header_names_generator_spec_and_seed_and_remakes_the_trace(tmp_path):
    out = tmp_path / "trace.csv"
    make_trace("--corpus-trace", "breath-cough", "--seed", 17, "--out", out)
    fields, zones = _header(out.read_text())
    assert fields["generator"].startswith("control_core.signals.breathing.generate_breathing")
    assert fields["trace"] == "breath-cough"
    assert fields["seed"] == "17" and fields["rate_hz"] == "50"
    spec = _spec_from_json(fields["spec"])
    assert spec == CORPUS["breath-cough"]
    remade = generate_breathing(spec, 1 / float(fields["rate_hz"]), int(fields["seed"]))
    assert [z[0] for z in zones] == [z.name for z in remade.zones]
    np.testing.assert_allclose([z[1] for z in zones], [z.t0_s for z in remade.zones], atol=1e-6)


def test_scenario_option_takes_corpus_names_too(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    make_trace("--scenario", "breath-hold", "--seed", 2, "--out", a)
    make_trace("--corpus-trace", "breath-hold", "--seed", 2, "--out", b)
    assert a.read_text() == b.read_text()


def test_paper_scenario_is_written_and_cut(tmp_path):
    out = tmp_path / "sine.csv"
    make_trace("--scenario", "paper-sinusoid", "--rate", 20, "--duration", 80, "--out", out)
    text = out.read_text()
    fields, zones = _header(text)
    assert fields["generator"].startswith("control_core.signals.scenarios.builtin_scenario")
    assert "spec" not in fields
    expected = builtin_scenario("paper-sinusoid", 0.05, 0).truncated(80.0)
    _assert_same_trajectory(parse_trajectory_csv(text, str(out), 0.05), expected)
    assert [z[0] for z in zones] == ["normal-1", "marker-loss", "normal-2"]


def test_overrides_change_the_spec(tmp_path):
    out = tmp_path / "trace.csv"
    make_trace(
        "--corpus-trace", "breath-regular", "--duration", 60, "--period", 5, "--period-cv", 0.2,
        "--amplitude", 20, "--amplitude-cv", 0.25, "--drift", "0,1.5,-0.5",
        "--deep-breath-rate", 1, "--cough-rate", 2, "--hold-rate", 0.5,
        "--marker-loss-rate", 3, "--out", out,
    )  # fmt: skip
    spec = _spec_from_json(_header(out.read_text())[0]["spec"])
    assert spec == dataclasses.replace(
        CORPUS["breath-regular"],
        duration_s=60.0,
        period_s=5.0,
        period_cv=0.2,
        amplitude_mm=20.0,
        amplitude_cv=0.25,
        drift_mm_per_min=(0.0, 1.5, -0.5),
        deep_breath_rate_per_min=1.0,
        cough_rate_per_min=2.0,
        breath_hold_rate_per_min=0.5,
        marker_loss_rate_per_min=3.0,
    )
    parsed = parse_trajectory_csv(out.read_text(), str(out), 0.02)
    _assert_same_trajectory(parsed, generate_breathing(spec, 0.02, 0))


def test_same_seed_same_file_other_seed_other_file(tmp_path):
    files = [tmp_path / f"{i}.csv" for i in range(3)]
    for path, seed in zip(files, (1, 1, 2), strict=True):
        make_trace("--corpus-trace", "breath-irregular", "--seed", seed, "--out", path)
    assert files[0].read_text() == files[1].read_text() != files[2].read_text()


def test_list_prints_every_scenario_with_its_description(capsys):
    assert make_trace("--list") == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(SCENARIOS)
    for line, (name, text) in zip(lines, SCENARIOS.items(), strict=True):
        assert line.split()[0] == name and line.endswith(text)
    assert set(CORPUS) <= {line.split()[0] for line in lines}


# ------------------------------------------------------------------ overwriting


def test_an_existing_file_is_kept_without_force(tmp_path):
    out = tmp_path / "trace.csv"
    out.write_text("precious\n")
    with pytest.raises(BadOption, match="^--out: .*exists.*--force"):
        make_trace("--corpus-trace", "breath-fast", "--out", out)
    assert out.read_text() == "precious\n"
    assert make_trace("--corpus-trace", "breath-fast", "--out", out, "--force") == 0
    assert out.read_text().startswith("# couchtrack make-trace")


# ------------------------------------------------------------------ bad options


@pytest.mark.parametrize(
    ("argv", "option"),
    [
        (["--corpus-trace", "breath-fast", "--rate", 0], "--rate"),
        (["--corpus-trace", "breath-fast", "--rate", 4], "--rate"),
        (["--corpus-trace", "breath-fast", "--rate", "nan"], "--rate"),
        (["--corpus-trace", "breath-fast", "--rate", 5000], "--rate"),
        (["--scenario", "paper-sinusoid", "--rate", 5], "--rate"),
        (["--corpus-trace", "breath-fast", "--period", 0.2], "--period"),
        (["--corpus-trace", "breath-fast", "--period-cv", 0.9], "--period-cv"),
        (["--corpus-trace", "breath-fast", "--amplitude", -1], "--amplitude"),
        (["--corpus-trace", "breath-fast", "--amplitude-cv", -0.1], "--amplitude-cv"),
        (["--corpus-trace", "breath-fast", "--drift", "0,9,0"], "--drift"),
        (["--corpus-trace", "breath-fast", "--cough-rate", -1], "--cough-rate"),
        (["--corpus-trace", "breath-fast", "--hold-rate", 5], "--hold-rate"),
        (["--corpus-trace", "breath-fast", "--marker-loss-rate", 40], "--marker-loss-rate"),
        (["--corpus-trace", "breath-fast", "--deep-breath-rate", 7], "--deep-breath-rate"),
        (["--corpus-trace", "breath-fast", "--duration", 0], "--duration"),
        (["--scenario", "paper-sinusoid", "--duration", 500], "--duration"),
        (["--scenario", "paper-sinusoid", "--duration", -1], "--duration"),
        (["--scenario", "paper-bilinear", "--period", 4], "--period"),
        (["--scenario", "paper-bilinear", "--drift", "0,1,0"], "--drift"),
    ],
)
def test_impossible_option_is_named(tmp_path, argv, option):
    out = tmp_path / "trace.csv"
    with pytest.raises(BadOption, match=f"^{option}: ") as info:
        make_trace(*argv, "--out", out)
    assert isinstance(info.value, BAD_INPUT)  # cli.py turns it into exit status 2
    assert not out.exists()


def test_out_is_required_and_must_be_writable(tmp_path):
    with pytest.raises(BadOption, match="^--out: required"):
        make_trace("--corpus-trace", "breath-fast")
    with pytest.raises(BadOption, match="^--out: cannot write"):
        make_trace("--corpus-trace", "breath-fast", "--out", tmp_path / "no" / "such.csv")


@pytest.mark.parametrize(
    "argv",
    [
        ["--scenario", "breath-none"],
        ["--corpus-trace", "paper-sinusoid"],
        ["--scenario", "paper-sinusoid", "--corpus-trace", "breath-fast"],
        ["--corpus-trace", "breath-fast", "--drift", "1,2"],
        ["--corpus-trace", "breath-fast", "--drift", "a,b,c"],
        ["--corpus-trace", "breath-fast", "--seed", "x"],
        [],
    ],
)
def test_malformed_command_lines_are_argparse_errors(argv, capsys):
    with pytest.raises(SystemExit) as info:
        _parser().parse_args(["make-trace", *argv])
    assert info.value.code == 2
    assert "error:" in capsys.readouterr().err


_MAIN = """
import sys
from server.cli import BAD_INPUT, build_parser
from server.make_trace_command import add_make_trace_parser, run_make_trace_command
import argparse
parser = argparse.ArgumentParser(prog="couchtrack")
add_make_trace_parser(parser.add_subparsers(dest="command", required=True))
args = parser.parse_args(sys.argv[1:])
try:
    sys.exit(run_make_trace_command(args))
except BAD_INPUT as exc:
    print(f"couchtrack {args.command}: error: {exc}", file=sys.stderr)
    sys.exit(2)
"""


def test_as_a_command_exit_status_and_message(tmp_path):
    def run(*argv):
        cmd = [sys.executable, "-c", _MAIN, "make-trace", *map(str, argv)]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=60)

    out = tmp_path / "t.csv"
    ok = run("--corpus-trace", "breath-regular", "--out", out)
    assert ok.returncode == 0, ok.stderr
    again = run("--corpus-trace", "breath-regular", "--out", out)
    assert again.returncode == 2 and "--out" in again.stderr and "Traceback" not in again.stderr
    bad = run("--corpus-trace", "breath-regular", "--period", 0, "--out", tmp_path / "x.csv")
    assert bad.returncode == 2 and "--period: period_s" in bad.stderr

"""``couchtrack make-trace``: write a built-in scenario or a breathing-corpus trace as a
trajectory CSV (DESIGN.md, "Trajectory CSV").

::

    couchtrack make-trace (--scenario NAME | --corpus-trace NAME) [--seed N] [--duration S]
                          [--rate HZ] [--period S] [--amplitude MM] [...] --out FILE.csv [--force]
    couchtrack make-trace --list

The file starts with ``#`` comment lines naming the generator, the specification (JSON) and
the seed, so the trace can be made again; then the columns ``t``, the moving axes and
``valid``.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import math
from pathlib import Path

import numpy as np

from control_core.profile import AXES
from control_core.signals.breathing import CORPUS, BreathingSpec, generate_breathing
from control_core.signals.scenarios import SCENARIOS, builtin_scenario
from control_core.signals.trajectory import Trajectory
from server.options import BadOption

DEFAULT_RATE_HZ = 50.0
RATE_LIMITS_HZ = (5.0, 1000.0)
"""Accepted --rate (Hz): the CSV contract's minimum, and a sane maximum."""
TIME_DECIMALS = 6
"""Decimals of the written times (s) when the sample time is a whole number of us."""
POSITION_DECIMALS = 4
"""Decimals of the written positions (mm): 0.1 um, far below any tracker's noise."""

SPEC_OPTIONS: tuple[tuple[str, str], ...] = (
    ("duration", "duration_s"),
    ("period", "period_s"),
    ("period_cv", "period_cv"),
    ("amplitude", "amplitude_mm"),
    ("amplitude_cv", "amplitude_cv"),
    ("drift", "drift_mm_per_min"),
    ("deep_breath_rate", "deep_breath_rate_per_min"),
    ("cough_rate", "cough_rate_per_min"),
    ("hold_rate", "breath_hold_rate_per_min"),
    ("marker_loss_rate", "marker_loss_rate_per_min"),
)
"""Option (argparse dest) and the BreathingSpec field it overrides."""


def _per_axis(text: str) -> tuple[float, ...]:
    """argparse type: ``LAT,LONG,VERT`` as three floats."""
    parts = text.split(",")
    if len(parts) != len(AXES):
        raise argparse.ArgumentTypeError(f"expected LAT,LONG,VERT (3 numbers), not {text!r}")
    try:
        return tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not 3 numbers: {text!r}") from None


def add_make_trace_parser(sub: argparse._SubParsersAction) -> None:
    """Add the ``make-trace`` sub-command.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        What ``ArgumentParser.add_subparsers`` returned; the sub-command's name is
        ``make-trace``.
    """
    p = sub.add_parser(
        "make-trace",
        help="write a built-in scenario or a breathing-corpus trace as a trajectory CSV",
        description="Write a target trajectory CSV (t, moving axes, valid) from a built-in "
        "scenario or a breathing-corpus specification, with the generator, specification "
        "and seed in its comment header.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--scenario", metavar="NAME", choices=sorted(SCENARIOS), help="a built-in scenario"
    )
    src.add_argument(
        "--corpus-trace", metavar="NAME", choices=sorted(CORPUS), help="a breathing-corpus trace"
    )
    src.add_argument("--list", action="store_true", help="list the scenarios and corpus traces")
    p.add_argument("--seed", type=int, default=0, help="realisation (default 0, the corpus's own)")
    p.add_argument(
        "--rate",
        type=float,
        default=DEFAULT_RATE_HZ,
        metavar="HZ",
        help="sample rate, Hz (default 50)",
    )
    p.add_argument("--out", metavar="FILE", help="the CSV file to write")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    p.add_argument("--duration", type=float, metavar="S", help="length, s (a paper scenario: cut)")
    corpus = p.add_argument_group("breathing specification overrides (corpus traces only)")
    corpus.add_argument("--period", type=float, metavar="S", help="mean period, s")
    corpus.add_argument("--period-cv", type=float, metavar="X", help="period variation (CV)")
    corpus.add_argument("--amplitude", type=float, metavar="MM", help="mean peak to peak, mm")
    corpus.add_argument("--amplitude-cv", type=float, metavar="X", help="amplitude variation (CV)")
    corpus.add_argument("--drift", type=_per_axis, metavar="LAT,LONG,VERT", help="drift, mm/min")
    corpus.add_argument(
        "--deep-breath-rate", type=float, metavar="PER_MIN", help="deep breaths/min"
    )
    corpus.add_argument("--cough-rate", type=float, metavar="PER_MIN", help="coughs per minute")
    corpus.add_argument(
        "--hold-rate", type=float, metavar="PER_MIN", help="breath-holds per minute"
    )
    corpus.add_argument(
        "--marker-loss-rate", type=float, metavar="PER_MIN", help="tracker drop-outs per minute"
    )


def run_make_trace_command(args: argparse.Namespace) -> int:
    """Write the trace (or print the list with --list).

    Parameters
    ----------
    args : argparse.Namespace
        Parsed by the parser of :func:`add_make_trace_parser`.

    Returns
    -------
    int
        The exit status, 0.

    Raises
    ------
    BadOption
        For an impossible option (naming it), an existing --out without --force, or a file
        that cannot be written.
    """
    if args.list:
        print(list_text(), end="")
        return 0
    if not args.out:
        raise BadOption("--out: required (the CSV file to write)")
    ts_s = 1.0 / _rate(args.rate)
    name = args.corpus_trace or args.scenario
    if name in CORPUS:
        spec = spec_from_args(CORPUS[name], args)
        trajectory = generate_breathing(spec, ts_s, args.seed, name)
        header = _header(name, args.seed, args.rate, spec, "generate_breathing(spec, ts_s, seed)")
    else:
        trajectory = _paper_scenario(name, ts_s, args)
        header = _header(name, args.seed, args.rate, None, "builtin_scenario(name, ts_s, seed)")
    _write(Path(args.out), header + trajectory_csv(trajectory), args.force)
    return 0


def list_text() -> str:
    """The built-in scenarios, one per line: name, then description."""
    width = max(map(len, SCENARIOS))
    return "".join(f"{name:<{width}}  {text}\n" for name, text in SCENARIOS.items())


def _rate(rate_hz: float) -> float:
    """--rate checked against RATE_LIMITS_HZ."""
    low, high = RATE_LIMITS_HZ
    if not (math.isfinite(rate_hz) and low <= rate_hz <= high):
        raise BadOption(f"--rate: must be in [{low:g}, {high:g}] Hz, not {rate_hz}")
    return rate_hz


def spec_from_args(spec: BreathingSpec, args: argparse.Namespace) -> BreathingSpec:
    """``spec`` with each given override applied, validated one option at a time."""
    for option, field in SPEC_OPTIONS:
        value = getattr(args, option)
        if value is not None:
            try:
                spec = dataclasses.replace(spec, **{field: value})
            except ValueError as exc:
                raise BadOption(f"--{option.replace('_', '-')}: {exc}") from None
    return spec


def _paper_scenario(name: str, ts_s: float, args: argparse.Namespace) -> Trajectory:
    """A built-in scenario outside the corpus: no overrides; --duration can only cut it."""
    for option, _ in SPEC_OPTIONS:
        if option != "duration" and getattr(args, option) is not None:
            flag = f"--{option.replace('_', '-')}"
            raise BadOption(f"{flag}: only for breathing-corpus traces, not {name}")
    try:
        trajectory = builtin_scenario(name, ts_s, args.seed)
    except ValueError as exc:
        raise BadOption(f"--rate: {exc}") from None
    if args.duration is None:
        return trajectory
    if not 0 < args.duration <= trajectory.duration_s:
        raise BadOption(
            f"--duration: must be in (0, {trajectory.duration_s:g}] s for {name}, "
            f"not {args.duration}"
        )
    return trajectory.truncated(args.duration)


def _header(name: str, seed: int, rate_hz: float, spec: BreathingSpec | None, call: str) -> str:
    """The comment lines: what made the trace and how to make it again."""
    module = "control_core.signals." + ("breathing" if spec is not None else "scenarios")
    lines = [
        "couchtrack make-trace",
        f"generator: {module}.{call}",
        f"trace: {name}",
        f"seed: {seed}",
        f"rate_hz: {rate_hz:g}",
    ]
    if spec is not None:
        lines.append("spec: " + json.dumps(dataclasses.asdict(spec)))
    lines.append("positions: target relative to the couch top (mm), truth without tracker noise")
    return "".join(f"# {line}\n" for line in lines)


def trajectory_csv(trajectory: Trajectory) -> str:
    """The trajectory as CSV: ``# zone: NAME T0 T1`` comment lines, the column header
    ``t,<moving axes>,valid``, then one row a sample (t in s, positions in mm).
    """
    columns = [AXES.index(axis) for axis in trajectory.moving_axes]
    zones = "".join(
        f"# zone: {z.name} {z.t0_s:.{TIME_DECIMALS}f} {z.t1_s:.{TIME_DECIMALS}f}\n"
        for z in trajectory.zones
    )
    head = ",".join(["t", *trajectory.moving_axes, "valid"])
    values = io.StringIO()
    np.savetxt(
        values,
        np.column_stack([trajectory.target_mm[:, columns], trajectory.valid]),
        fmt=[f"%.{POSITION_DECIMALS}f"] * len(columns) + ["%d"],
        delimiter=",",
    )
    times = _time_text(trajectory.t_s, trajectory.ts_s)
    rows = values.getvalue().splitlines()
    return zones + head + "\n" + "".join(f"{t},{r}\n" for t, r in zip(times, rows, strict=True))


def _time_text(t_s: np.ndarray, ts_s: float) -> list[str]:
    """Times that parse back onto the same sample grid ``k * ts_s``.

    With a sample time of whole microseconds, TIME_DECIMALS decimals are exact; otherwise
    (30 Hz: 0.0333... s) the shortest text that round-trips each float is written.
    """
    if abs(ts_s * 10**TIME_DECIMALS - round(ts_s * 10**TIME_DECIMALS)) < 1e-6:
        return [f"{t:.{TIME_DECIMALS}f}" for t in t_s]
    return [repr(float(t)) for t in t_s]


def _write(path: Path, text: str, force: bool) -> None:
    """Write ``text`` to ``path``; refuse an existing file unless ``force``."""
    try:
        with path.open("w" if force else "x", encoding="utf-8", newline="\n") as f:
            f.write(text)
    except FileExistsError:
        raise BadOption(f"--out: {path} exists; use --force to overwrite it") from None
    except OSError as exc:
        raise BadOption(f"--out: cannot write {path}: {exc.strerror or exc}") from None

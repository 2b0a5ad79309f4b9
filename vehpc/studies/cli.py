"""The `vehpc` command line: `vehpc reproduce quarter-car|roll-yaw|obstacle`,
`vehpc design quarter-car|rollover`, `vehpc reliability rollover` and `vehpc
ride half-car`, each
writing `report.md` and figures into `--out`."""

import argparse
import dataclasses
import math
import pathlib
import sys
from collections.abc import Callable

from .._cache import rarer_full_collections
from ._design_study import design_quarter_car
from ._obstacle import reproduce_obstacle
from ._quarter_car import reproduce_quarter_car
from ._report import Report
from ._ride import ride_comfort
from ._roll_yaw import reproduce_roll_yaw
from ._rollover import rollover_design, rollover_probability


@dataclasses.dataclass(frozen=True)
class _Study:
    """A command's study: what runs it and its defaults."""

    run: Callable[..., Report]  # called as run(out, n_mc=samples, **options)
    samples: int  # the default of --samples
    out: str  # the default of --out
    options: tuple[str, ...] = ()  # further arguments, passed by name


# (command, study) -> the study; the parser's choices come from here.
STUDIES = {
    ("reproduce", "quarter-car"): _Study(
        reproduce_quarter_car, 2000, "results/quarter-car"
    ),
    ("reproduce", "roll-yaw"): _Study(reproduce_roll_yaw, 2000, "results/roll-yaw"),
    ("reproduce", "obstacle"): _Study(reproduce_obstacle, 500, "results/obstacle"),
    ("design", "quarter-car"): _Study(
        design_quarter_car, 2000, "results/design", options=("lam", "steps")
    ),
    ("design", "rollover"): _Study(rollover_design, 200_000, "results/rollover-design"),
    ("reliability", "rollover"): _Study(
        rollover_probability, 1_000_000, "results/rollover"
    ),
    ("ride", "half-car"): _Study(ride_comfort, 2000, "results/ride"),
}


def _count(minimum: int):
    """An argparse type: an integer of at least `minimum`."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected an integer, got {text!r}"
            ) from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value

    return parse


def _weight(text: str) -> float:
    """An argparse type: a finite number >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be finite and >= 0, got {text}")
    return value


def _check_out(parser: argparse.ArgumentParser, out: str) -> str:
    """`out` as a folder that exists or can be made, or an argparse error."""
    path = pathlib.Path(out)
    for part in (path, *path.parents):
        if part.exists() and not part.is_dir():
            parser.error(f"argument --out: {str(part)!r} is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        parser.error(f"argument --out: cannot create {out!r}: {err.strerror}")
    return out


def _studies(command: str) -> list[str]:
    return [study for c, study in STUDIES if c == command]


def _command(sub, command: str, summary: str, samples: str) -> argparse.ArgumentParser:
    """The subcommand `command`: its study, `--out` and `--samples`."""
    parser = sub.add_parser(command, help=summary)
    parser.add_argument("study", choices=_studies(command))
    parser.add_argument("--out", default=None, help="output folder")
    parser.add_argument("--samples", type=_count(2), default=None, help=samples)
    return parser


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vehpc", description="Uncertainty propagation for vehicle dynamics."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _command(
        sub,
        "reproduce",
        "reproduce a study of the paper",
        "Monte Carlo samples (quarter-car, roll-yaw 2000; obstacle 500)",
    )
    des = _command(
        sub,
        "design",
        "a design study under uncertainty",
        "Monte Carlo check samples (quarter-car 2000, rollover 200000)",
    )
    des.add_argument(
        "--lam", type=_weight, default=3.0, help="quarter-car: weight of Std[J] (3)"
    )
    des.add_argument(
        "--steps", type=_count(1), default=60, help="quarter-car: Adam steps (60)"
    )
    _command(
        sub,
        "reliability",
        "a failure probability study",
        "direct Monte Carlo solves of the reference (1000000)",
    )
    _command(
        sub,
        "ride",
        "ride comfort on a random road (ISO 8608, ISO 2631-1)",
        "Monte Carlo runs (2000)",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line on `argv` (default: `sys.argv[1:]`).

    Prints the report's markdown on stdout and progress on stderr; bad
    arguments exit with status 2 before any study starts.

    **Returns:** the exit status, 0.
    """
    parser = _parser()
    args = parser.parse_args(argv)
    rarer_full_collections()
    study = STUDIES[args.command, args.study]
    out = _check_out(parser, args.out or study.out)
    samples = study.samples if args.samples is None else args.samples
    options = {name: getattr(args, name) for name in study.options}
    report = study.run(out, n_mc=samples, **options)
    print(report, end="")
    print(f"\nwrote {out}/report.md", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

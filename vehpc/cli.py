"""The `vehpc` command line."""

import argparse
import math
import pathlib
import sys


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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="vehpc", description="Uncertainty propagation for vehicle dynamics."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    rep = sub.add_parser("reproduce", help="reproduce a study of the paper")
    rep.add_argument("study", choices=["quarter-car", "roll-yaw", "obstacle"])
    rep.add_argument("--out", default=None, help="output folder")
    rep.add_argument(
        "--samples",
        type=_count(2),
        default=None,
        help="Monte Carlo samples (quarter-car, roll-yaw 2000; obstacle 500)",
    )
    des = sub.add_parser("design", help="a design study under uncertainty")
    des.add_argument("study", choices=["quarter-car"])
    des.add_argument("--out", default=None, help="output folder")
    des.add_argument("--lam", type=_weight, default=3.0, help="weight of Std[J] (3)")
    des.add_argument("--steps", type=_count(1), default=60, help="Adam steps (60)")
    des.add_argument(
        "--samples",
        type=_count(2),
        default=2000,
        help="Monte Carlo check samples (2000)",
    )
    args = parser.parse_args(argv)
    default = "results/design" if args.command == "design" else f"results/{args.study}"
    out = _check_out(parser, args.out or default)
    if args.samples is None:
        args.samples = 500 if args.study == "obstacle" else 2000
    if args.command == "design" and args.study == "quarter-car":
        from .studies import design_quarter_car

        print(
            design_quarter_car(out, lam=args.lam, steps=args.steps, n_mc=args.samples)
        )
        print(f"\nwrote {out}/report.md", file=sys.stderr)
    if args.command == "reproduce" and args.study == "quarter-car":
        from .studies import reproduce_quarter_car

        print(reproduce_quarter_car(out, n_mc=args.samples).markdown, end="")
        print(f"\nwrote {out}/report.md", file=sys.stderr)
    if args.command == "reproduce" and args.study == "obstacle":
        from .studies import reproduce_obstacle

        print(reproduce_obstacle(out, n_mc=args.samples).tables)
        print(f"\nwrote {out}/report.md", file=sys.stderr)
    if args.command == "reproduce" and args.study == "roll-yaw":
        from .studies import reproduce_roll_yaw

        print(reproduce_roll_yaw(out, n_mc=args.samples).tables)
        print(f"\nwrote {out}/report.md", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

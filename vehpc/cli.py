"""The `vehpc` command line."""

import argparse
import sys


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
        type=int,
        default=None,
        help="Monte Carlo samples (quarter-car, roll-yaw 2000; obstacle 500)",
    )
    des = sub.add_parser("design", help="a design study under uncertainty")
    des.add_argument("study", choices=["quarter-car"])
    des.add_argument("--out", default=None, help="output folder")
    des.add_argument("--lam", type=float, default=3.0, help="weight of Std[J] (3)")
    des.add_argument("--steps", type=int, default=60, help="Adam steps (60)")
    des.add_argument(
        "--samples", type=int, default=2000, help="Monte Carlo check samples (2000)"
    )
    args = parser.parse_args(argv)
    if args.command == "design" and args.study == "quarter-car":
        from ._design import design_quarter_car

        out = args.out or "results/design"
        print(
            design_quarter_car(out, lam=args.lam, steps=args.steps, n_mc=args.samples)
        )
        print(f"\nwrote {out}/report.md", file=sys.stderr)
    if args.command == "reproduce" and args.study == "quarter-car":
        from ._reproduce import reproduce_quarter_car

        out = args.out or "results/quarter-car"
        print(reproduce_quarter_car(out, n_mc=args.samples or 2000))
        print(f"\nwrote {out}/report.md", file=sys.stderr)
    if args.command == "reproduce" and args.study == "obstacle":
        from ._reproduce_obstacle import reproduce_obstacle

        out = args.out or "results/obstacle"
        print(reproduce_obstacle(out, n_mc=args.samples or 500))
        print(f"\nwrote {out}/report.md", file=sys.stderr)
    if args.command == "reproduce" and args.study == "roll-yaw":
        from ._reproduce_roll_yaw import reproduce_roll_yaw

        out = args.out or "results/roll-yaw"
        print(reproduce_roll_yaw(out, n_mc=args.samples or 2000))
        print(f"\nwrote {out}/report.md", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

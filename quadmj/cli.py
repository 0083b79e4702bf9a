"""The ``quadmj`` command line: a thin shell over the Python API.

Exit codes: 0 success, 1 a run or check that failed, 2 bad usage or bad input.
Heavy modules are imported inside the commands, so ``quadmj --help`` stays fast.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

__all__ = ["main"]

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit code 2) instead of a usage dump."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n(see '{self.prog} --help')\n")


def _cmd_check_model(args: argparse.Namespace) -> int:
    from quadmj.checkmodel import check_model

    result = check_model(args.model, samples=args.samples, seed=args.seed)
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
    else:
        print(result.format())
    return EXIT_OK if result.passed else EXIT_FAILED


def _build_parser() -> argparse.ArgumentParser:
    from quadmj import __version__

    parser = _Parser(
        prog="quadmj",
        description=(
            "Planar quadrotor with a suspended load: analytic model, MuJoCo twin, "
            "optimal trajectories and LQR/MPC tracking."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"quadmj {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    p = sub.add_parser(
        "check-model",
        help="check the MuJoCo twin against the analytic model",
        description=(
            "Compare an MJCF with the report's analytic model: (a) accelerations at random "
            "states and inputs, (b) mjd_transitionFD against the analytic A, B (the "
            "difference must shrink as dt^2), (c) open-loop rollouts against the continuous "
            "solution. Exit code 1 when (a) or (b) is out of tolerance."
        ),
        epilog=(
            "examples:\n  quadmj check-model\n  quadmj check-model --model my_twin.xml --json\n"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--model", metavar="FILE", help="MJCF to check (default: the shipped twin)")
    p.add_argument(
        "--samples", type=_positive_int, default=1000, help="random states for (a) (default 1000)"
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=_cmd_check_model)
    return parser


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI with ``argv`` (default ``sys.argv[1:]``); returns the exit code."""
    parser = _build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version and usage errors
        return int(exc.code or 0)
    from quadmj.errors import InputError

    try:
        return args.func(args)
    except (InputError, FileNotFoundError) as exc:
        print(f"quadmj {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"quadmj {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

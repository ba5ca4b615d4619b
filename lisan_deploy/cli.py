"""What every command-line entry point shares: one-line errors, a non-zero exit, no traceback, and
argument types that refuse out-of-range values at parse time (argparse then prints the usage and
one line naming the flag)."""

from __future__ import annotations

import argparse
import math
import sys
from typing import Callable, Sequence

from .errors import LisanError


def run_main(prog: str, main: Callable[[Sequence[str] | None], int | None], argv: Sequence[str] | None = None) -> int:
    """Run `main(argv)`; a LisanError or a missing file becomes `prog: error: ...` on stderr and exit 2."""
    try:
        code = main(argv)
        sys.stdout.flush()  # a broken pipe shows here, inside the handlers, not at interpreter exit
    except LisanError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `lisan-inspect ... | head`: the reader left; stop quietly, as cat does
        import os

        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())  # no second error when Python flushes stdout at exit
        except (OSError, ValueError):
            pass
        return 141  # 128 + SIGPIPE, what the shell reports for a command killed by a broken pipe
    except FileNotFoundError as exc:
        print(f"{prog}: error: no such file: {exc.filename}", file=sys.stderr)
        return 2
    except OSError as exc:  # a folder where a file should go, a file where a folder should, permissions
        where = f": {exc.filename}" if exc.filename else ""
        print(f"{prog}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    return int(code or 0)


SEED_LIMIT = 2 ** 63  # seeds travel in MCAP metadata and JSON messages as 64-bit integers


def count(minimum: int = 1) -> Callable[[str], int]:
    """An argparse type: an integer >= minimum."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        return value

    parse.__name__ = "count"  # argparse names the type in its messages
    return parse


def seed(text: str) -> int:
    """An argparse type: a seed, an integer in [0, 2^63)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 0 <= value < SEED_LIMIT:
        raise argparse.ArgumentTypeError(f"a seed must lie in [0, 2^63), got {value}")
    return value


def real(minimum: float | None = None, maximum: float | None = None, exclusive_minimum: bool = False
         ) -> Callable[[str], float]:
    """An argparse type: a finite float in [minimum, maximum] (or (minimum, maximum] if exclusive)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
        if minimum is not None and (value < minimum or (exclusive_minimum and value == minimum)):
            raise argparse.ArgumentTypeError(f"must be {'above' if exclusive_minimum else 'at least'} {minimum:g}, "
                                             f"got {value:g}")
        if maximum is not None and value > maximum:
            raise argparse.ArgumentTypeError(f"must be at most {maximum:g}, got {value:g}")
        return value

    parse.__name__ = "number"
    return parse

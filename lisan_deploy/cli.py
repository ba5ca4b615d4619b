"""What every command-line entry point shares: one-line errors, a non-zero exit, no traceback."""

from __future__ import annotations

import sys
from typing import Callable, Sequence

from .errors import LisanError


def run_main(prog: str, main: Callable[[Sequence[str] | None], int | None], argv: Sequence[str] | None = None) -> int:
    """Run `main(argv)`; a LisanError or a missing file becomes `prog: error: ...` on stderr and exit 2."""
    try:
        code = main(argv)
    except LisanError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except FileNotFoundError as exc:
        print(f"{prog}: error: no such file: {exc.filename}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    return int(code or 0)

"""What every command-line entry point shares: one-line errors, a non-zero exit, no traceback, and
argument types that refuse out-of-range values at parse time (argparse then prints one line naming
the flag, `prog: error: argument --steps: must be at least 1, got 0`, without the usage, and exits 2)."""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
from typing import Callable, Iterator, Mapping, Sequence

from ..errors import LisanError
from ..fixedpoint.arith import weight_bits_problem
from ..seeds import SEED_LIMIT, parse_seeds  # noqa: F401  (re-exported for the commands)


class Examples(str):
    """An epilog printed as written (one example command a line), while descriptions and flag help wrap."""


def examples(*commands: str) -> Examples:
    """The epilog of a --help: `examples:` then each command on its own line."""
    return Examples("examples:\n" + "\n".join(f"  {c}" for c in commands))


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """ArgumentDefaultsHelpFormatter that keeps an `Examples` epilog verbatim and adds `(default: X)` only
    where it says something: not for a default of None or False (a switch), nor where the help text
    already states its default."""

    def _fill_text(self, text, width, indent):
        if isinstance(text, Examples):
            return "".join(indent + line for line in text.splitlines(keepends=True))
        return super()._fill_text(text, width, indent)

    def _get_help_string(self, action):
        text = action.help or ""
        if action.default is None or action.default is False or "default" in text:
            return text
        return super()._get_help_string(action)


class OneLineErrorParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr, `prog: error: message`, exit 2: the line
    that names the flag, without the usage (8-25 lines here) that argparse prints above it. `--help` is
    where the usage is."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def add_version(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """`--version`: `prog 0.1.0` on stdout, exit 0 (the toolkit's version, as in netlists and logs)."""
    from .. import __version__

    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}",
                        help="print the toolkit's version and exit")
    return parser


def command_parser(prog: str, description: str, *example_lines: str) -> OneLineErrorParser:
    """A command's parser: one-line errors, the description, `examples:` (one command a line) as the epilog,
    `(default: X)` where it says something (HelpFormatter), and --version."""
    parser = OneLineErrorParser(prog=prog, description=description, epilog=examples(*example_lines),
                                formatter_class=HelpFormatter)
    add_version(parser)
    return parser


@contextlib.contextmanager
def flag_hints(hints: Mapping[type[LisanError], Callable[[LisanError], str]]) -> Iterator[None]:
    """Inside: a library error of a type in `hints` is raised again as `hints[type](exc)`, one line that adds
    the flag acting on it (the library states what is wrong in its own terms, never naming a flag)."""
    try:
        yield
    except LisanError as exc:
        for kind, hint in hints.items():
            if isinstance(exc, kind):
                raise LisanError(hint(exc)) from None
        raise


def run_main(prog: str, main: Callable[[Sequence[str] | None], int | None], argv: Sequence[str] | None = None) -> int:
    """Run `main(argv)`; a LisanError or a missing file becomes `prog: error: ...` on stderr and exit 2."""
    quiet_mujoco_log()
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


def _no_mujoco_log_file(mujoco) -> None:
    """MuJoCo's default log handler appends every warning to MUJOCO_LOG.TXT in the working directory (and
    prints it): keep the console line, drop the file. MuJoCo >= 3.4 has mjLogConfig (`logto_file`);
    older versions get a warning callback that prints what the default handler would have printed."""
    config_type = getattr(mujoco, "MjLogConfig", None)
    if config_type is not None:
        config = config_type.get()
        config.logto_file = False
        config.set()
    elif hasattr(mujoco, "set_mju_user_warning"):
        mujoco.set_mju_user_warning(lambda msg: print(f"WARNING: {msg}", file=sys.stderr))


class _AfterMujocoImport:
    """A meta-path finder that configures mujoco right after its first import (importing it up front would
    cost every command, lisan-inspect included, a third of a second)."""

    def find_spec(self, name, path=None, target=None):
        if name != "mujoco":
            return None
        import importlib.util

        sys.meta_path.remove(self)  # once; and so that find_spec below finds the real package
        spec = importlib.util.find_spec(name)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        loader, exec_module = spec.loader, spec.loader.exec_module

        def exec_then_configure(module):
            exec_module(module)
            try:
                _no_mujoco_log_file(module)
            except Exception:  # never let the log setting stop a command
                pass

        loader.exec_module = exec_then_configure
        return spec


def quiet_mujoco_log() -> None:
    """No MUJOCO_LOG.TXT in the user's working directory from any command (now, or when mujoco is imported)."""
    if "mujoco" in sys.modules:
        try:
            _no_mujoco_log_file(sys.modules["mujoco"])
        except Exception:
            pass
    elif not any(isinstance(f, _AfterMujocoImport) for f in sys.meta_path):
        sys.meta_path.insert(0, _AfterMujocoImport())


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def count(minimum: int = 1, maximum: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer >= minimum (and <= maximum, if given)."""

    def parse(text: str) -> int:
        value = _integer(text)
        if maximum is not None and not minimum <= value <= maximum:
            raise argparse.ArgumentTypeError(f"must lie in {minimum}..{maximum}, got {value}")
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        return value

    parse.__name__ = "count"  # argparse names the type in its messages
    return parse


def weight_bits(text: str) -> int:
    """An argparse type: a weight width the fixed-point model supports (lisan_deploy.fixedpoint.arith)."""
    value = _integer(text)
    problem = weight_bits_problem(value)
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return value


def seed(text: str) -> int:
    """An argparse type: a seed, an integer in [0, 2^63)."""
    value = _integer(text)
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


def fraction_or_percent(text: str) -> float:
    """An argparse type: a share as a fraction in [0, 1] ("0.95") or a percent ("95", "95%"): a value above 1,
    or one written with %, is a percent. Returns the fraction."""
    raw = text.strip()
    percent = raw.endswith("%")
    try:
        value = float(raw.removesuffix("%").strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a fraction (0.95) or a percent (95 or 95%), got {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"must be a fraction in [0, 1] or a percent in [0, 100], got {text!r}")
    if percent or value > 1:
        if value > 100:
            raise argparse.ArgumentTypeError(f"a percent is at most 100, got {text!r}")
        value /= 100
    return value


fraction_or_percent.__name__ = "share"



"""Seeds: the range a seed may take and the written forms of a list of seeds."""

from __future__ import annotations

from .errors import LisanError

SEED_LIMIT = 2 ** 63  # seeds travel in MCAP metadata and JSON messages as 64-bit integers


def parse_seeds(value) -> list[int]:
    """`"0-9"`, `"0,3,5"`, an int or a list of ints: distinct non-negative seeds, in order."""
    if isinstance(value, int) and not isinstance(value, bool):
        seeds = [value]
    elif isinstance(value, str):
        seeds = []
        for part in value.replace(" ", "").split(","):
            lo, dash, hi = part.partition("-")
            if not lo.isdigit() or (dash and not hi.isdigit()):
                raise LisanError(f"seeds {value!r}: write a range 0-9 or a list 0,3,5")
            if dash and int(hi) < int(lo):
                raise LisanError(f"seeds {value!r}: the range {part} runs backwards (write {hi}-{lo})")
            seeds += list(range(int(lo), int(hi) + 1)) if dash else [int(lo)]
    elif isinstance(value, list) and all(isinstance(s, int) and not isinstance(s, bool) for s in value):
        seeds = list(value)
    else:
        raise LisanError(f"seeds {value!r}: write a range 0-9 or a list 0,3,5")
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise LisanError(f"seeds {value!r}: give at least one seed, none negative, none repeated")
    return seeds

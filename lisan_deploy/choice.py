"""`Choice`: the base of every concept with a fixed set of variants (the encoder's coding, the lateral
topology, the reset, the runtime backend, ...), so that each is one enum and code asks its members,
not strings compared across files.

A member is a `str` equal to its value, the variant's name as configurations, checkpoints, netlists,
run.json and the command line spell it: it compares equal to that name, JSON and orjson write it as
that name, and str() and f-strings give it (a plain `(str, Enum)` formats as `Class.MEMBER`).
"""

from __future__ import annotations

import enum


class Choice(str, enum.Enum):
    def __str__(self) -> str:
        return self.value

    @classmethod
    def values(cls) -> tuple[str, ...]:
        """The variants' names, in definition order (flag help texts, argparse `choices`)."""
        return tuple(m.value for m in cls)

    @classmethod
    def refusal(cls, value: object, what: str) -> str:
        """The one-line message for a `value` that names no variant: `<what> must be one of a, b, not 'x'`."""
        return f"{what} must be one of {', '.join(cls.values())}, not {value!r}"

    @classmethod
    def coerce(cls, value: object):
        """The member named `value` (or `value` itself); anything else unchanged, for a check to refuse."""
        return cls(value) if isinstance(value, str) and value in cls.values() else value

    @classmethod
    def parse(cls, value: object, what: str):
        """The member named `value` (or `value` itself); ValueError with `refusal`'s message otherwise."""
        member = cls.coerce(value)
        if not isinstance(member, cls):
            raise ValueError(cls.refusal(value, what))
        return member

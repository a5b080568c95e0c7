"""The force-accumulation methods: their names, the study's numbers and the kernels' codes."""

from __future__ import annotations

from typing import Union

from .build import kernels as _kernels

#: Force-accumulation methods, in the order of the study plus the two textbook fixes.
METHODS: tuple[str, ...] = (
    "critical",
    "full-list",
    "critical-boundary",
    "hybrid",
    "multicolour",
    "atomic",
    "private",
)


def _kernel_codes() -> dict[str, int]:
    """Each method's code in the kernels, by name: the kernels' ``Method`` enum, whose
    member ``FULL_LIST`` is "full-list".  "unprotected" (action-reaction without
    protection) races on purpose and exists for the tests only."""
    return {m.name.lower().replace("_", "-"): int(m) for m in _kernels.Method}


_CODES = _kernel_codes()
_ALIASES = {"1": "critical", "2": "full-list", "3": "critical-boundary", "4": "hybrid",
            "5": "multicolour", "multicolor": "multicolour"}


def method_name(method: Union[str, int]) -> str:
    """Canonical name of a method given by name or by the study's number 1-5."""
    key = str(method).strip().lower()
    key = _ALIASES.get(key, key)
    if key not in _CODES:
        raise ValueError(
            f"method: unknown method {method!r}; choose one of {', '.join(METHODS)} "
            "(or the study's numbers 1-5)"
        )
    return key


def step_method(method: Union[str, int]) -> str:
    """Canonical name of a method that :meth:`ParticleSystem.step` runs (every one but
    the racy test variant)."""
    method_code(method)
    return method_name(method)


def method_code(method: Union[str, int], racy_ok: bool = False) -> int:
    """The kernels' code of a method given by name or number; ``"unprotected"`` (which
    races on purpose) only with ``racy_ok``."""
    name = method_name(method)
    if name == "unprotected" and not racy_ok:
        raise ValueError("method: 'unprotected' races on purpose (it exists to show that the race "
                         f"checks catch it); choose one of {', '.join(METHODS)}")
    return _CODES[name]

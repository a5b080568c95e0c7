"""The errors a run or a state raises: :class:`SimulationError` and :class:`OverlapError`."""

from __future__ import annotations

from .build import kernels as _kernels


class SimulationError(RuntimeError):
    """A run stopped because the state became unphysical.

    ``step`` is the step after which it stopped (the system holds the consistent
    state at the end of that step), ``particles`` the caller ids involved, and
    ``reason`` one of ``"overlap"`` (a pair deeper than half the smaller radius),
    ``"wall overlap"`` (a sphere deeper than half its radius in a wall),
    ``"escaped"`` (a centre beyond a wall), ``"too fast"`` (a sphere moved more
    than the smallest diameter in one step, far enough for two spheres to pass
    through each other unseen) or ``"nonfinite"`` (a velocity or coordinate
    overflowed).  A step that runs out of memory raises MemoryError and leaves a
    failure of reason ``"out of memory"`` (the step stopped half done), which the
    next step reports as this error.
    """

    def __init__(self, message: str, step: int, particles: tuple[int, ...], reason: str):
        super().__init__(message)
        self.step = step
        self.particles = particles
        self.reason = reason

    def __reduce__(self):
        # pickled with its fields (a process pool hands a worker's failure back so)
        return (type(self), (str(self), self.step, self.particles, self.reason))


class OverlapError(ValueError):
    """Positions refused because two spheres overlap by more than half the smaller radius.

    Raised by the constructor, the ``positions`` setter and :meth:`ParticleSystem.from_state`
    before anything changes.  ``particles`` is the pair (caller ids), ``depth`` the overlap.
    Such a pair is far past what the contact law is meant for (a pair that deep in a run
    stops it too): move the spheres apart or make them smaller.
    """

    def __init__(self, message: str, particles: tuple[int, int], depth: float):
        super().__init__(message)
        self.particles, self.depth = particles, depth

    def __reduce__(self):
        return (type(self), (str(self), self.particles, self.depth))

    @classmethod
    def of(cls, where: str, a: int, b: int, depth: float, advice: str) -> "OverlapError":
        """The refusal of pair (a, b) found in ``where``, lower id first."""
        a, b = min(a, b), max(a, b)
        return cls(f"{where}: particles {a} and {b} overlap by {depth:.4g}, more than half the "
                   f"smaller radius; {advice}", (a, b), depth)


def kernel_error(err: tuple, step: int, smallest_radius: float) -> SimulationError:
    """The :class:`SimulationError` of the kernels' error record ``err`` (code, particle,
    second particle or axis, value) after ``step``; ``smallest_radius`` sizes the
    ``"too fast"`` message."""
    code, a, b, val = err
    s = step
    if code == _kernels.Error.E_OVERLAP:
        # lower id first: which of the two a method's loop saw first is not news
        a, b = min(a, b), max(a, b)
        return SimulationError(
            f"step {s}: particles {a} and {b} overlap by {val:.4g}, more than half the "
            "smaller radius; reduce dt or the impact speed, or raise kn", s, (a, b), "overlap")
    if code == _kernels.Error.E_ESCAPED:
        axis = "xyz"[b]
        return SimulationError(
            f"step {s}: particle {a} crossed the {axis} wall (coordinate {val:.6g}); "
            "reduce dt or the impact speed", s, (a,), "escaped")
    if code == _kernels.Error.E_WALL:
        return SimulationError(
            f"step {s}: particle {a} overlaps the {'xyz'[b]} wall by {val:.4g}, more than half "
            "its radius; reduce dt or the impact speed, or raise kn", s, (a,), "wall overlap")
    if code == _kernels.Error.E_FAST:
        return SimulationError(
            f"step {s}: particle {a} moved {val:.4g} in one step, more than the smallest "
            f"diameter {2.0 * smallest_radius:.4g}: spheres could pass through each "
            "other unseen; reduce dt", s, (a,), "too fast")
    if b > 0:
        return SimulationError(
            f"step {s}: particle {a}'s {'xyz'[b - 1]} coordinate {val:g} overflowed (beyond "
            "+-1e300); the time step is too large for this scene", s, (a,), "nonfinite")
    return SimulationError(
        f"step {s}: particle {a} has a non-finite velocity; the time step is too large "
        "for this scene", s, (a,), "nonfinite")

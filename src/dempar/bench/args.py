"""argparse value types shared by the benchmark sub-commands."""

from __future__ import annotations

import argparse
import math
from pathlib import Path


def _items(text: str) -> list[str]:
    """The comma-separated items of ``text``; an empty one ("1,,2", ",1") is refused,
    as libgomp refuses it in OMP_NUM_THREADS."""
    items = [v.strip() for v in text.split(",")]
    if any(not v for v in items):
        raise argparse.ArgumentTypeError(f"expected comma-separated values with none empty, "
                                         f"got {text!r}")
    return items


def methods(text: str) -> tuple[str, ...]:
    """Comma-separated method names or the study's numbers 1-5, or 'all'; canonical, unique."""
    import dempar

    if text.strip().lower() == "all":
        return tuple(dempar.METHODS)
    try:
        names = tuple(dict.fromkeys(dempar.methods.step_method(m) for m in _items(text)))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if not names:
        raise argparse.ArgumentTypeError(f"no method named in {text!r}")
    return names


def int_list(text: str, lo: int = 1) -> tuple[int, ...]:
    """Comma-separated integers >= lo, in the order given."""
    try:
        vals = tuple(int(v) for v in _items(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not vals or min(vals) < lo:
        raise argparse.ArgumentTypeError(f"expected integers >= {lo}, got {text!r}")
    return vals


def thread_list(text: str) -> tuple[int, ...]:
    """Comma-separated thread counts, 1 to the kernels' maximum."""
    from ..threads import MAX_THREADS

    vals = tuple(dict.fromkeys(int_list(text)))        # each count timed once
    if max(vals) > MAX_THREADS:
        raise argparse.ArgumentTypeError(f"thread counts go up to {MAX_THREADS}, got {max(vals)}")
    return vals


def threads(text: str) -> int:
    """One thread count, 1 to the kernels' maximum."""
    from ..threads import MAX_THREADS

    v = _one_int(text, 1)
    if v > MAX_THREADS:
        raise argparse.ArgumentTypeError(f"thread counts go up to {MAX_THREADS}, got {v}")
    return v


def nonneg_float(text: str) -> float:
    """One finite number >= 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return v


def float_list(text: str) -> tuple[float, ...]:
    """Comma-separated finite numbers > 0."""
    try:
        vals = tuple(float(v) for v in _items(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not vals or min(vals) <= 0 or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"expected finite numbers > 0, got {text!r}")
    return vals


def positive_int(text: str) -> int:
    """One integer >= 1."""
    return _one_int(text, 1)


def nonneg_int(text: str) -> int:
    """One integer >= 0."""
    return _one_int(text, 0)


def _one_int(text: str, lo: int) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < lo:
        raise argparse.ArgumentTypeError(f"expected an integer >= {lo}, got {v}")
    return v


def side_by_side_parser(doc: str, *, methods_default: str, repeats_default: int) -> argparse.ArgumentParser:
    """Options of the bench/ scripts that time variants of one warmed settle bed side by side.

    ``--methods`` and ``--threads`` parse to tuples; :func:`warmup_steps` resolves
    ``--warmup``.
    """
    from ..scenes import SIZES

    p = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="output prefix (writes .json and .md)")
    p.add_argument("--size", default="small", choices=list(SIZES), help="settle size (default small)")
    p.add_argument("--steps", type=positive_int, default=1000,
                   help="timed steps per sample (default 1000)")
    p.add_argument("--warmup", type=nonneg_int, default=None,
                   help="warm-up steps (default: the benchmark's, 5000 at small)")
    p.add_argument("--methods", type=methods, default=methods_default, help="comma-separated methods")
    p.add_argument("--threads", type=thread_list, default="1,2",
                   help="comma-separated thread counts timed")
    p.add_argument("--repeats", type=positive_int, default=repeats_default,
                   help=f"interleaved repeats (default {repeats_default})")
    return p


def writable_folder(p: argparse.ArgumentParser, folder: Path, extra=()) -> None:
    """Make ``folder`` and write to it once before anything is measured (so that a bad
    --out fails at once, not after the run); ``extra`` paths in it must not be folders."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        for path in extra:
            if path.is_dir():
                raise IsADirectoryError(f"{path} is a folder")
        probe = folder / ".dempar-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        p.error(f"--out {folder}: cannot write there ({exc.strerror or exc})")


def output_paths(p: argparse.ArgumentParser, out: Path) -> tuple[Path, Path]:
    """``--out`` PREFIX as (PREFIX.json, PREFIX.md), its folder checked by
    :func:`writable_folder`."""
    if out.suffix in (".json", ".md"):
        out = out.with_suffix("")
    if not out.name or out.name in (".", ".."):
        p.error(f"--out {str(out)!r}: give a file prefix, e.g. results/cell-order-small")
    paths = (out.with_name(out.name + ".json"), out.with_name(out.name + ".md"))
    writable_folder(p, out.parent, paths)
    return paths


def warmup_steps(args: argparse.Namespace) -> int:
    """``--warmup``, or the benchmark's default for the bed's height."""
    from ..scenes import SIZES
    from .scaling import default_warmup

    return args.warmup if args.warmup is not None else default_warmup(SIZES[args.size][1])

"""What it costs numba to take a kernel's arguments: which container unboxes cheapest.

The engine's step takes 33 arrays (10 of the model, 23 of the per-env state); numba types and
unboxes every argument at every call from Python, which is most of a single env's step. This
script times one call of a compiled kernel that reads one entry of each of 33 arrays, with
the arrays handed over as:

* ``positional``: 33 arguments, as the engine takes them today;
* ``tuple``: one plain tuple of the 33 arrays;
* ``namedtuple``: a model NamedTuple (10 fields) and a data NamedTuple (23 fields), the
  "Model"/"Data" pair;
* ``record``: one structured array, a row per env, the 33 fields nested arrays of a record
  (one array to unbox; the field shapes are part of the dtype, so every n, C and repeat is
  another compilation);
* ``flat``: one float64 buffer of all 33 (the monitor's state today: fields at offsets), the
  floor of what one array costs.

It prints the median time per call (us) over ``--repeats`` runs of ``--calls`` calls each;
nothing is written. Run with ``python -m flexarm_gym.scripts.kernel_args_benchmark``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import NamedTuple

import numba as nb
import numpy as np

N_MODEL = 10
N_DATA = 23


class _Model(NamedTuple):
    a0: np.ndarray
    a1: np.ndarray
    a2: np.ndarray
    a3: np.ndarray
    a4: np.ndarray
    a5: np.ndarray
    a6: np.ndarray
    a7: np.ndarray
    a8: np.ndarray
    a9: np.ndarray


_Data = NamedTuple("_Data", [(f"d{i}", np.ndarray) for i in range(N_DATA)])


@nb.njit(cache=True)
def _positional(
    a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, d0, d1, d2, d3, d4, d5, d6, d7, d8, d9, d10, d11,
    d12, d13, d14, d15, d16, d17, d18, d19, d20, d21, d22,
):  # fmt: skip
    return (
        a0[0] + a1[0] + a2[0] + a3[0] + a4[0] + a5[0] + a6[0] + a7[0] + a8[0] + a9[0]
        + d0[0] + d1[0] + d2[0] + d3[0] + d4[0] + d5[0] + d6[0] + d7[0] + d8[0] + d9[0]
        + d10[0] + d11[0] + d12[0] + d13[0] + d14[0] + d15[0] + d16[0] + d17[0] + d18[0]
        + d19[0] + d20[0] + d21[0] + d22[0]
    )  # fmt: skip


@nb.njit(cache=True)
def _one_tuple(arrays):
    total = 0.0
    for k in nb.literal_unroll(arrays):
        total += k[0]
    return total


@nb.njit(cache=True)
def _pair(model, data):
    total = 0.0
    for k in nb.literal_unroll(model):
        total += k[0]
    for k in nb.literal_unroll(data):
        total += k[0]
    return total


@nb.njit(cache=True)
def _record(rows):
    row = rows[0]
    return row["a0"][0] + row["d0"][0] + row["d22"][0]


@nb.njit(cache=True)
def _flat(buffer):
    return buffer[0] + buffer[4 * (N_MODEL + N_DATA) - 1]


def _time_call(call, calls: int, repeats: int) -> float:
    call()  # compile or load the cache
    per_call = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            call()
        per_call.append((time.perf_counter() - start) / calls * 1e6)
    return statistics.median(per_call)


def main(argv: list[str] | None = None) -> dict[str, float]:
    """Time each container and print a table.

    Args:
        argv: Command-line arguments (default: sys.argv).

    Returns:
        The median microseconds per call of each container.
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args(argv)
    arrays = [np.ones(4) for _ in range(N_MODEL + N_DATA)]
    model = _Model(*arrays[:N_MODEL])
    data = _Data(*arrays[N_MODEL:])
    fields = [(f"a{i}", np.float64, (4,)) for i in range(N_MODEL)]
    fields += [(f"d{i}", np.float64, (4,)) for i in range(N_DATA)]
    rows = np.ones(1, dtype=np.dtype(fields))
    as_tuple = tuple(arrays)
    buffer = np.concatenate(arrays)
    results = {
        "positional": _time_call(lambda: _positional(*arrays), args.calls, args.repeats),
        "tuple": _time_call(lambda: _one_tuple(as_tuple), args.calls, args.repeats),
        "namedtuple": _time_call(lambda: _pair(model, data), args.calls, args.repeats),
        "record": _time_call(lambda: _record(rows), args.calls, args.repeats),
        "flat": _time_call(lambda: _flat(buffer), args.calls, args.repeats),
    }
    print(f"{'container':<12} {'us/call':>8}   (33 arrays, median of {args.repeats})")
    for name, us in results.items():
        print(f"{name:<12} {us:8.2f}")
    return results


def cli() -> int:
    """Console entry point."""
    main()
    return 0


if __name__ == "__main__":
    raise SystemExit(cli())

"""Compute the GGX albedo tables (kernel/ggx_tables.npz) by numerical integration.

    ./ember python tools/ggx_tables.py [--only ggx_E,ggx_Eavg] [--out kernel/ggx_tables.npz]

Every entry is an integral over the visible-normal square (kernel/ggx_tables.py says which and
on which grid); about an hour on one core for all of them. --only recomputes some tables and
keeps the others from the existing file. tests/stats/test_ggx_tables.py checks stored entries
against independent quadratures, so a table that no longer matches its definition fails there.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ember.kernel import ggx_tables


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="", help="comma-separated table names (default: all)")
    ap.add_argument("--out", type=Path, default=ggx_tables.PATH)
    args = ap.parse_args()
    names = [n for n in args.only.split(",") if n] or list(ggx_tables.SHAPES)
    unknown = set(names) - set(ggx_tables.SHAPES)
    if unknown:
        ap.error(f"unknown tables {sorted(unknown)}; known: {', '.join(ggx_tables.SHAPES)}")
    stored = {}
    if args.out.exists():
        with np.load(args.out) as data:
            stored = {k: data[k] for k in data.files}
    for name in names:
        t0 = time.perf_counter()

        def progress(table, done, total, t0=t0):
            print(f"  {table}: {done}/{total} slices, {time.perf_counter() - t0:.0f} s", flush=True)

        stored[name] = ggx_tables.integrate_table(name, progress).astype(np.float32)
        print(f"{name}: {stored[name].shape} in {time.perf_counter() - t0:.0f} s", flush=True)
        np.savez_compressed(args.out, **stored)


if __name__ == "__main__":
    main()

"""Derivation time per bundled model: structure test, closed form, certificate.

    python bench/derive.py [--points N] [MODEL ...]

Prints one row per model with the wall time of each stage and the total, all
measured in this one run (machines are shared; compare rows, not runs).
"""
from __future__ import annotations

import argparse
import glob
import os
import time

from flatnr import load_model
from flatnr.flat.certificate import certify_transform
from flatnr.flat.derive import derive_transform


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="*")
    parser.add_argument("--points", type=int, default=1000)
    args = parser.parse_args()
    root = os.path.join(os.path.dirname(__file__), "..", "models")
    paths = args.models or sorted(glob.glob(os.path.join(root, "*.toml")))
    print(f"{'model':<20} {'flat':<5} {'closed':<7} {'derive [s]':>10} {'certify [s]':>11} {'total [s]':>9}")
    for path in paths:
        model = load_model(path)
        t0 = time.perf_counter()
        t = derive_transform(model, timeout=600, certify=False)
        t1 = time.perf_counter()
        cert_ok = ""
        if t.flat:
            cert = certify_transform(t, points=args.points)
            cert_ok = "" if cert.ok else " (certificate failed)"
        t2 = time.perf_counter()
        print(f"{model.name:<20} {str(t.flat):<5} {str(t.closed_form):<7} {t1 - t0:>10.2f} {t2 - t1:>11.2f} "
              f"{t2 - t0:>9.2f}{cert_ok}")


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""Whole-process CPU of two commands, run alternately:

    bench/pair.py REPS "CMD A" "CMD B"

runs A, then B, REPS times, and prints the median CPU seconds of each (user +
system, from wait4's rusage, microsecond resolution), the median peak RSS, and
the median of the per-pair ratios B/A with their range. On a host whose speed
drifts (a shared VM), the ratio of two runs made one after the other is what
stays comparable; BENCHMARKS.md quotes these medians. The commands' output is
discarded; CMD is split on whitespace (no shell, so no quoting inside it).
Exits 1 if a command fails. The peak RSS counts the forked interpreter
before exec (about 14 MB here), so it is a floor for small runs."""
import os
import statistics as st
import subprocess
import sys


def run(cmd):
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, ru = os.wait4(p.pid, 0)
    if status != 0:
        sys.exit(f"failed (wait status {status}): {' '.join(cmd)}")
    return ru.ru_utime + ru.ru_stime, ru.ru_maxrss / 1024


def main():
    if len(sys.argv) != 4 or not sys.argv[1].isdigit() or int(sys.argv[1]) < 1:
        sys.exit(__doc__)
    reps, a, b = int(sys.argv[1]), sys.argv[2].split(), sys.argv[3].split()
    ra, rb = [], []
    for _ in range(reps):
        ra.append(run(a))
        rb.append(run(b))
    ratios = [y[0] / x[0] for x, y in zip(ra, rb)]
    print(
        "A %.4f s %.0f MB  B %.4f s %.0f MB  median pair ratio %.3f (min %.3f max %.3f)"
        % (
            st.median(x[0] for x in ra),
            st.median(x[1] for x in ra),
            st.median(x[0] for x in rb),
            st.median(x[1] for x in rb),
            st.median(ratios),
            min(ratios),
            max(ratios),
        )
    )


if __name__ == "__main__":
    main()

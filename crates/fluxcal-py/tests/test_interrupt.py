"""Ctrl-C stops a long fit: the package looks for signals while the
library works, asks it to stop, and raises KeyboardInterrupt; the next
call works as usual."""

import os
import signal
import threading

import numpy as np
import pytest

import fluxcal


@pytest.mark.skipif(not hasattr(signal, "SIGINT") or os.name != "posix", reason="POSIX signals")
def test_a_long_fit_is_interrupted_and_the_next_one_runs():
    rng = np.random.default_rng(0)
    n = 400_000
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1)[:, None]
    m = np.ascontiguousarray(v * 49_000.0 * np.array([1.01, 0.99, 1.0]) + 100.0)
    f = np.full(n, 49_000.0)
    timer = threading.Timer(0.3, lambda: os.kill(os.getpid(), signal.SIGINT))
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            # Auto with cross-validation on all samples: tens of fits, far
            # longer than the timer.
            fluxcal.fit(m, f, model="auto", folds=10, warm_start=False)
    finally:
        timer.cancel()
    cal = fluxcal.fit(m[:5000], f[:5000], model="linear")
    assert cal.report["converged"]

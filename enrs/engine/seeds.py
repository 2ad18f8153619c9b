"""Random streams: run i of a Monte Carlo with root seed s uses ``SeedSequence(s, spawn_key=(i,))``.

Each run has four sub-streams (initial truth state, process noise, measurement noise, events),
so a run's numbers depend only on the root seed and its index, never on the batch.
"""

from __future__ import annotations

import numpy as np

#: Sub-streams of a run's SeedSequence (spawn_key=(run, stream)).
_STREAM_X0, _STREAM_PROCESS, _STREAM_MEAS, _STREAM_EVENTS = 0, 1, 2, 3


def run_seed_sequence(seed: int, run: int, stream: int | None = None) -> np.random.SeedSequence:
    """The SeedSequence of run ``run`` (= ``SeedSequence(seed).spawn(N)[run]``), or of one of its streams."""
    key = (int(run),) if stream is None else (int(run), int(stream))
    return np.random.SeedSequence(int(seed), spawn_key=key)

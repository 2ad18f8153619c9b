"""The scenario: trajectory + GPS selection history + transponders (one cached build per profile).

``build_scenario("fighter")`` gives everything the measurement models need at trajectory
sample k: the aircraft state (``scenario.traj``), the ECEF state of the SV on each of the 4
channels (``sv_state``), which slot a channel tracks (``slot``), the SV-change events, and
the transponder positions and visibility.

A build takes a few seconds (the profile's integration, the SV selection at every sample), so
it is cached in the process and on disk: ``data/cache/scenarios/<key>.pickle``, the key a
digest of everything the build reads (the profile name and step, this package's source, the
profile, constellation and transponder files, the NumPy version). Set ``ENRS_CACHE_DIR`` to
put the cache elsewhere, or to ``off`` to build every time. Processes that want the same build
at once (two notebooks starting together on a fresh clone) take turns on an advisory lock
(``.<profile>-dt<step>.lock`` beside the files): the first builds and writes it, the others then
read it instead of building it too.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from enrs.scenario.constellation import SelectionHistory, SVEvent, load_constellation, select
from enrs.scenario.profiles import Trajectory, build_profile
from enrs.scenario.transponders import Transponders, load_transponders

__all__ = ["Scenario", "build_scenario", "cache_dir", "fill_disk_cache", "on_disk"]


@dataclass(frozen=True, eq=False)
class Scenario:
    """Trajectory, SV selection and transponders of one profile.

    ``transponder_visible`` (n, 6) bool: site j sees the aircraft at sample k.
    """

    name: str
    traj: Trajectory
    selection: SelectionHistory
    transponders: Transponders
    transponder_visible: np.ndarray

    def __post_init__(self) -> None:
        self.transponder_visible.setflags(write=False)

    def _check(self, k: int, channel: int | None = None) -> int:
        k = int(k)
        if not 0 <= k < len(self.traj):
            raise IndexError(f"sample {k} is outside scenario {self.name!r} (0..{len(self.traj) - 1})")
        if channel is not None and not 0 <= int(channel) < self.selection.slots.shape[1]:
            n_ch = self.selection.slots.shape[1]
            raise IndexError(f"SV channel {channel!r} does not exist (0..{n_ch - 1})")
        return k

    def sv_state(self, k: int, channel: int) -> tuple[np.ndarray, np.ndarray]:
        """ECEF position (ft) and velocity (ft/s) of the SV on ``channel`` at sample ``k``."""
        k = self._check(k, channel)
        return self.selection.r_sv[k, channel], self.selection.v_sv[k, channel]

    def slot(self, k: int, channel: int) -> str:
        """Name of the GPS slot tracked by ``channel`` at sample ``k``."""
        return self.selection.slot_name(self._check(k, channel), channel)

    @property
    def sv_events(self) -> tuple[SVEvent, ...]:
        """SV changes after the initial assignment (time, sample, channel, old slot, new slot)."""
        return self.selection.changes

    def sv_changed(self, k: int, channel: int) -> bool:
        """True when ``channel`` took a new SV at sample ``k`` (its SV states must restart)."""
        k = self._check(k, channel)
        return k > 0 and self.selection.slots[k, channel] != self.selection.slots[k - 1, channel]

    @property
    def transponder_positions(self) -> np.ndarray:
        """(6, 3) ECEF site positions, ft."""
        return self.transponders.r_ecef

    def visible_transponders(self, k: int) -> tuple[int, ...]:
        """Indices (0..5) of the transponders that see the aircraft at sample ``k``."""
        return tuple(int(j) for j in np.flatnonzero(self.transponder_visible[self._check(k)]))


def build_scenario(profile_name: str, dt: float = 0.1) -> Scenario:
    """The scenario of profile ``profile_name`` sampled every ``dt`` s (cached on name, dt)."""
    return _build_scenario_cached(str(profile_name), float(dt))


_ROOT = Path(__file__).resolve().parents[2]


def cache_dir() -> Path | None:
    """The on-disk scenario cache (``$ENRS_CACHE_DIR/scenarios``, default ``data/cache/scenarios``)."""
    env = os.environ.get("ENRS_CACHE_DIR")
    if env is not None and env.strip().lower() in ("", "0", "off", "none"):
        return None
    return (Path(env) if env else _ROOT / "data" / "cache") / "scenarios"


def _key(profile_name: str, dt: float) -> str:
    """Digest of every input of a build: the arguments, the package's source and its data files."""
    h = hashlib.sha256(f"{profile_name}|{dt!r}|numpy {np.__version__}".encode())
    data = _ROOT / "data"
    files = sorted(Path(__file__).resolve().parent.glob("*.py"))
    files += sorted((data / "profiles").glob("*.yaml"))
    files += [data / "gps_constellation.csv", data / "transponders.csv"]
    for f in files:
        h.update(f.name.encode())
        h.update(f.read_bytes() if f.exists() else b"")
    return h.hexdigest()[:32]


@contextlib.contextmanager
def _turn(lock: Path):
    """Hold an exclusive advisory lock on the file ``lock`` (fcntl) while the block runs.

    Without fcntl, or where the lock file cannot be made (read-only cache), the block runs
    unlocked: the lock only saves a second build of the same scenario, never needed for
    correctness (the file is written atomically either way).
    """
    try:
        import fcntl

        lock.parent.mkdir(parents=True, exist_ok=True)
        fh = open(lock, "a")  # held open for the block, closed below
    except (ImportError, OSError):
        yield
        return
    try:
        fcntl.flock(fh, fcntl.LOCK_EX)
        yield
    finally:
        fh.close()  # releases the lock


def _cache_path(directory: Path, profile_name: str, dt: float) -> Path:
    # one file per (profile, dt): the notebooks and tests use several steps of one profile at once
    return directory / f"{profile_name}-dt{dt!r}-{_key(profile_name, dt)}.pickle"


def on_disk(profile_name: str, dt: float = 0.1) -> bool:
    """Whether the on-disk cache holds this code's build of the scenario (False with the cache off).

    Only the file's presence: a process that needs the scenario loads it (or builds it again when
    the file cannot be read).
    """
    directory = cache_dir()
    return directory is not None and _cache_path(directory, str(profile_name), float(dt)).is_file()


def fill_disk_cache(profile_name: str, dt: float = 0.1) -> bool:
    """Make sure the on-disk cache holds the scenario, whatever this process holds in memory.

    Loads or builds it under the cache's lock (:func:`build_scenario` would return a copy held in
    memory without touching the disk). For workers forked to fill the cache ahead of the jobs
    that read it. False with the cache off.
    """
    directory = cache_dir()
    if directory is None:
        return False
    if not on_disk(profile_name, dt):
        _from_disk(directory, str(profile_name), float(dt))
    return True


@functools.lru_cache(maxsize=8)
def _build_scenario_cached(profile_name: str, dt: float) -> Scenario:
    directory = cache_dir()
    if directory is None:
        return _build(profile_name, dt)
    return _from_disk(directory, profile_name, dt)


def _from_disk(directory: Path, profile_name: str, dt: float) -> Scenario:
    """The scenario read from the cache, or built and written there (one build at a time per file)."""
    tag = f"dt{dt!r}"
    path = _cache_path(directory, profile_name, dt)
    with _turn(directory / f".{profile_name}-{tag}.lock"):
        if path.exists():
            try:
                with open(path, "rb") as fh:
                    sc = pickle.load(fh)
                sc.transponder_visible.setflags(write=False)
                return sc
            except (OSError, pickle.UnpicklingError, EOFError, AttributeError):
                pass  # unreadable or from other code: build again
        sc = _build(profile_name, dt)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".{os.getpid()}.tmp")
            with open(tmp, "wb") as fh:
                pickle.dump(sc, fh, protocol=pickle.HIGHEST_PROTOCOL)
            os.replace(tmp, path)  # atomic: a reader without the lock sees the old file or the new one
            for old in path.parent.glob(f"{profile_name}-*.pickle"):  # builds of older code
                old_tag = old.name[len(profile_name) + 1:].split("-", 1)[0]
                if old != path and (old_tag == tag or not old_tag.startswith("dt")):  # no tag: old name
                    old.unlink(missing_ok=True)
        except OSError:
            pass  # a read-only or full disk only costs the cache
    return sc


def _build(profile_name: str, dt: float) -> Scenario:
    """The scenario built from its inputs (a few seconds: the profile, the SV selection)."""
    traj = build_profile(profile_name, dt)
    sel = select(traj, load_constellation())
    tp = load_transponders()
    return Scenario(profile_name, traj, sel, tp, tp.visible(traj.r_ecef))

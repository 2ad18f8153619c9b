"""General-error block F11 of the LN-93 error model (thesis Table B.1, states 1-13 of Table A.1).

The 13 "general" states are the Pinson (phi-angle) error states of a wander-azimuth
INS plus Litton's baro-inertial vertical channel:

* ``dtheta`` (1-3): small rotation from the true frame t to the computer frame c,
  ``C_t^c = I - [dtheta x]`` (position error as an angle);
* ``phi`` (4-6): small rotation from t to the platform frame p, ``C_t^p = I - [phi x]``,
  where p is the frame the computed attitude matrix refers to (``C_b^p`` = the numbers
  the computer holds for body-to-computer frame);
* ``dV`` (7-9): computed velocity components (in the computer frame) minus true
  velocity components (in the true frame), ``dV = V^c_c - V^t``; this component
  difference is what makes the horizontal gravity error vanish and puts the Schuler
  loop through ``f x phi`` (Britting 1971, ch. 11; Pinson 1963);
* ``dh`` (10) altitude error, ``dh_L`` (11) error of the 1 s lagged inertial altitude,
  ``dS3``, ``dS4`` (12, 13) the vertical channel aiding states.

Derivation (first order, true frame components, rho_z = 0):

* ``dtheta_dot = -rho x dtheta + drho``, ``drho = (-C_RY dV_y, C_RX dV_x, 0)``;
* ``phi_dot = -w_it x phi + Omega x dtheta + drho`` (+ gyro terms, Table B.3 ...);
* ``dV_dot = f x phi - (2 Omega + rho) x dV - (2 dOmega + drho) x V + dg`` with
  ``dOmega = Omega x dtheta`` and ``dg = (0, 0, 2 g/a dh)`` (+ accelerometer terms, B.2);
* the baro loop, with the loop error ``e = dh_L - dS4 - dh_B``:
  ``dh_dot = dV_z - k1 e - dS4``, ``dV_z_dot += -k2 e - dS3``, ``dh_L_dot = (dh - dh_L)/tau_L``,
  ``dS3_dot = k3 e``, ``dS4_dot = k4 (dh - dh_L) + (k4 - 1) dS4 + (k4/600) dh_B``.

Every nonzero entry is one row of :data:`_TERMS` (thesis row, column, expression,
printed term, note). :func:`F11` evaluates the expressions, the LaTeX of the book's
table is generated from the same expressions (:data:`F11_TERMS`), so the printed
table and the matrix cannot drift apart. Corrections of the printed table are
listed in docs/notes/ins_core.md.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from enrs.models.states import State, StateSet
from enrs.scenario import earth

__all__ = [
    "GENERAL_STATES",
    "F11_TERMS",
    "VerticalChannel",
    "load_vertical_channel",
    "F11",
    "F11_series",
    "F11_at",
    "baro_coupling",
]

_DATA = Path(__file__).resolve().parents[2] / "data" / "ln93_vertical_channel.yaml"

_SRC = "Table A.1 #"
GENERAL_STATES = StateSet(
    "LN93-general",
    (
        State("dtheta_x", r"\delta\theta_x", "rad", "x-component of vector angle from true to computer frame",
              _SRC + "1", "general"),
        State("dtheta_y", r"\delta\theta_y", "rad", "y-component of vector angle from true to computer frame",
              _SRC + "2", "general"),
        State("dtheta_z", r"\delta\theta_z", "rad", "z-component of vector angle from true to computer frame",
              _SRC + "3", "general"),
        State("phi_x", r"\phi_x", "rad", "x-component of vector angle from true to platform frame",
              _SRC + "4", "general"),
        State("phi_y", r"\phi_y", "rad", "y-component of vector angle from true to platform frame",
              _SRC + "5", "general"),
        State("phi_z", r"\phi_z", "rad", "z-component of vector angle from true to platform frame",
              _SRC + "6", "general"),
        State("dV_x", r"\delta V_x", "ft/s", "x-component of error in computed velocity", _SRC + "7",
              "general"),
        State("dV_y", r"\delta V_y", "ft/s", "y-component of error in computed velocity", _SRC + "8",
              "general"),
        State("dV_z", r"\delta V_z", "ft/s", "z-component of error in computed velocity", _SRC + "9",
              "general"),
        State("dh", r"\delta h", "ft", "error in vehicle altitude above reference ellipsoid", _SRC + "10",
              "general"),
        State("dh_L", r"\delta h_L", "ft", "error in lagged inertial altitude", _SRC + "11", "general"),
        State("dS3", r"\delta S_3", "ft/s^2", "error in vertical channel aiding state", _SRC + "12",
              "general"),
        State("dS4", r"\delta S_4", "ft/s", "error in vertical channel aiding state", _SRC + "13", "general"),
    ),
)

_OK = "as printed"
# (row, col) in thesis numbering (1-based), expression in the symbols of _symbols(),
# the term as printed in Table B.1, and a note.  One line per nonzero entry.
_TERMS: tuple[tuple[int, int, str, str, str], ...] = (
    # --- position angle: dtheta_dot = -rho x dtheta + drho ------------------------------
    (1, 3, "-rho_y", r"-\rho_y", _OK),
    (1, 8, "-C_RY", r"-C_{RY}", _OK),
    (2, 3, "rho_x", r"\rho_x", _OK),
    (2, 7, "C_RX", r"C_{RX}", _OK),
    (3, 1, "rho_y", r"\rho_y", _OK),
    (3, 2, "-rho_x", r"-\rho_x", _OK),
    # --- platform tilt: phi_dot = -w_it x phi + Omega x dtheta + drho --------------------
    (4, 2, "-Omega_z", r"-\Omega_z", _OK),
    (4, 3, "Omega_y", r"\Omega_y", _OK),
    (4, 5, "w_it_z", r"\omega_{it_x}", "corrected: (-w_it x phi)_x = w_it_z phi_y - w_it_y phi_z"),
    (4, 6, "-w_it_y", r"-\omega_{it_y}", _OK),
    (4, 8, "-C_RY", r"-C_{RY}", _OK),
    (5, 1, "Omega_z", r"\Omega_x", "corrected: (Omega x dtheta)_y = Omega_z dtheta_x - Omega_x dtheta_z"),
    (5, 3, "-Omega_x", r"-\Omega_x", _OK),
    (5, 4, "-w_it_z", r"-\omega_{it_x}", "corrected: (-w_it x phi)_y = -w_it_z phi_x + w_it_x phi_z"),
    (5, 6, "w_it_x", r"\omega_{it_x}", _OK),
    (5, 7, "C_RX", r"C_{RX}", _OK),
    (6, 1, "-Omega_y", r"-\Omega_y", _OK),
    (6, 2, "Omega_x", r"\Omega_x", _OK),
    (6, 4, "w_it_y", r"\omega_{it_y}", _OK),
    (6, 5, "-w_it_x", r"-\omega_{it_x}", _OK),
    # --- velocity: dV_dot = A x phi - (2 Omega + rho) x dV - (2 Omega x dtheta + drho) x V + dg
    (7, 1, "-2*V_y*Omega_y - 2*V_z*Omega_z", r"-2V_y\Omega_y - 2V_z\Omega_z", _OK),
    (7, 2, "2*V_y*Omega_x", r"2V_y\Omega_x", _OK),
    (7, 3, "2*V_z*Omega_x", r"2V_z\Omega_y",
     "corrected: -2 ((Omega x dtheta) x V)_x has dtheta_z coefficient 2 V_z Omega_x"),
    (7, 5, "-A_z", r"-A_z", _OK),
    (7, 6, "A_y", r"A_y", _OK),
    (7, 7, "-V_z*C_RX", r"-V_zC_{RX}", _OK),
    (7, 8, "2*Omega_z", r"2\Omega_z", _OK),
    (7, 9, "-rho_y - 2*Omega_y", r"-\rho_y - 2\Omega_y", _OK),
    (8, 1, "2*V_x*Omega_y", r"2V_x\Omega_y", _OK),
    (8, 2, "-2*V_x*Omega_x - 2*V_z*Omega_z", r"-2V_x\Omega_x - 2V_z\Omega_z", _OK),
    (8, 3, "2*V_z*Omega_y", r"2v_z\Omega_y", "as printed (lower-case v is an OCR/typesetting slip for V)"),
    (8, 4, "A_z", r"A_z", _OK),
    (8, 6, "-A_x", r"-A_x", _OK),
    (8, 7, "-2*Omega_z", r"-2\Omega_z", _OK),
    (8, 8, "-V_z*C_RY", r"-V_zC_{RY}", _OK),
    (8, 9, "rho_x + 2*Omega_x", r"\rho_x + 2\Omega_x", _OK),
    (9, 1, "2*V_x*Omega_z", r"2V_x\Omega_z", _OK),
    (9, 2, "2*V_y*Omega_z", r"2V_y\Omega_z", _OK),
    (9, 3, "-2*V_x*Omega_x - 2*V_y*Omega_y", r"-2V_y\Omega_y - 2V_z\Omega_x",
     "corrected: -2 ((Omega x dtheta) x V)_z has dtheta_z coefficient -2 (V_x Omega_x + V_y Omega_y)"),
    (9, 4, "-A_y", r"-A_y", _OK),
    (9, 5, "A_x", r"A_x", _OK),
    (9, 7, "rho_y + 2*Omega_y + V_x*C_RX", r"\rho_y + 2\Omega_y + V_xC_{RX}", _OK),
    (9, 8, "-rho_x - 2*Omega_x + V_y*C_RY", r"-\rho_x - 2\Omega_x + V_yC_{RY}", _OK),
    (9, 10, "2*g0_a", r"2g_o/a", "g_o = normal gravity at the sample, a = WGS-84 semi-major axis"),
    (9, 11, "-k2", r"-k_2", _OK),
    (9, 12, "-1", r"-1", _OK),
    (9, 13, "k2", r"k_2", _OK),
    # --- baro-inertial vertical channel (loop error e = dh_L - dS4 - dh_B) ----------------
    (10, 9, "1", r"1", _OK),
    (10, 11, "-k1", r"-k_1", _OK),
    (10, 13, "k1 - 1", r"k_1 - 1", _OK),
    (11, 10, "1/tau_L", r"1", "as printed with tau_L = 1 s (the lag is a parameter)"),
    (11, 11, "-1/tau_L", r"-1", "as printed with tau_L = 1 s"),
    (12, 11, "k3", r"k_3", _OK),
    (12, 13, "-k3", r"-k_3", _OK),
    (13, 10, "k4", r"k_4", _OK),
    (13, 11, "-k4", r"-k_4", _OK),
    (13, 13, "k4 - 1", r"k_4 - 1", _OK),
)

_LATEX = {
    "rho_x": r"\rho_x", "rho_y": r"\rho_y",
    "Omega_x": r"\Omega_x", "Omega_y": r"\Omega_y", "Omega_z": r"\Omega_z",
    "w_it_x": r"\omega_{it_x}", "w_it_y": r"\omega_{it_y}", "w_it_z": r"\omega_{it_z}",
    "V_x": "V_x", "V_y": "V_y", "V_z": "V_z", "A_x": "A_x", "A_y": "A_y", "A_z": "A_z",
    "C_RX": "C_{RX}", "C_RY": "C_{RY}", "g0_a": "g_o/a", "tau_L": r"\tau_L",
    "k1": "k_1", "k2": "k_2", "k3": "k_3", "k4": "k_4",
}
_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _latex(expr: str) -> str:
    """LaTeX of one term expression (symbols mapped, products juxtaposed)."""
    out = _TOKEN.sub(lambda m: _LATEX[m.group(0)], expr)
    return out.replace("*", "")


#: Every nonzero entry of F11 as (row, col, used_latex, printed_latex, note), thesis numbering.
F11_TERMS: tuple[tuple[int, int, str, str, str], ...] = tuple(
    (r, c, _latex(e), p, n) for r, c, e, p, n in _TERMS
)

_CODE = tuple((r - 1, c - 1, compile(e, f"<F11({r},{c})>", "eval")) for r, c, e, _, _ in _TERMS)
for _r, _c, _e, _p, _n in _TERMS:  # every symbol used must have a LaTeX form (fails at import)
    for _tok in _TOKEN.findall(_e):
        if _tok not in _LATEX:
            raise ValueError(f"F11 term ({_r},{_c}) uses unknown symbol {_tok!r}")


@dataclass(frozen=True)
class VerticalChannel:
    """Gains of the LN-93 baro-inertial vertical channel (Table B.1 rows 9-13, Table B.2 col. 23).

    Parameters
    ----------
    k1 : float
        Altitude-rate feedback of the loop error, 1/s (Table B.1 (10,11)).
    k2 : float
        Vertical-acceleration feedback of the loop error, 1/s^2 (Table B.1 (9,11)).
    k3 : float
        Integrator gain of the acceleration-bias state dS3, 1/s^3 (Table B.1 (12,11)).
    k4 : float
        Weight of the baro-rate state dS4 (dimensionless, Table B.1 (13,10)); must be < 1.
    tau_lag_s : float
        Lag of the lagged inertial altitude (Table B.1 (11,10) = 1/tau, printed 1).
    tau_baro_rate_s : float
        The 600 s of Table B.2 (13,23) = k4/600.
    sources : tuple of (str, str)
        (parameter, source) pairs from the data file.
    """

    k1: float
    k2: float
    k3: float
    k4: float
    tau_lag_s: float = 1.0
    tau_baro_rate_s: float = 600.0
    sources: tuple = ()

    def __post_init__(self) -> None:
        for name in ("k1", "k2", "k3", "tau_lag_s", "tau_baro_rate_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"vertical channel {name} must be a positive number, got {v!r}")
        if not (isinstance(self.k4, (int, float)) and np.isfinite(self.k4) and 0 <= self.k4 < 1):
            raise ValueError(f"vertical channel k4 must be in [0, 1), got {self.k4!r}")


def load_vertical_channel(path: str | Path | None = None) -> VerticalChannel:
    """Vertical-channel gains from ``data/ln93_vertical_channel.yaml`` (or ``path``).

    Each entry is a mapping with ``value``, ``unit`` and ``source``.
    """
    path = Path(path) if path is not None else _DATA
    try:
        raw = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"vertical channel file not found: {path}") from None
    if not isinstance(raw, dict):
        raise ValueError(f"{path}: expected a mapping of parameters, got {type(raw).__name__}")
    names = ("k1", "k2", "k3", "k4", "tau_lag_s", "tau_baro_rate_s")
    unknown = sorted(set(raw) - set(names))
    if unknown:
        raise ValueError(f"{path}: unknown vertical channel parameter {unknown[0]!r}")
    vals, srcs = {}, []
    for n in names:
        entry = raw.get(n)
        if not isinstance(entry, dict) or "value" not in entry or "source" not in entry:
            raise ValueError(f"{path}: parameter {n!r} needs a mapping with 'value' and 'source'")
        try:
            vals[n] = float(entry["value"])
        except (TypeError, ValueError):
            raise ValueError(f"{path}: parameter {n!r} has non-numeric value {entry['value']!r}") from None
        srcs.append((n, str(entry["source"])))
    return VerticalChannel(**vals, sources=tuple(srcs))


def baro_coupling(vc: VerticalChannel) -> dict[str, float]:
    """Column of the baro-altimeter error state dh_B in rows 9-13 (Table B.2 col. 23), by state name.

    ``(9,23) = k2, (10,23) = k1, (12,23) = -k3, (13,23) = k4/600`` as printed; the last
    is ``k4 * beta`` with ``beta = 1/tau_baro_rate_s`` (d(dh_B)/dt = -beta dh_B, so the
    baro-rate path of dS4 sees ``-k4 d(dh_B)/dt``).
    """
    return {"dV_z": vc.k2, "dh": vc.k1, "dS3": -vc.k3, "dS4": vc.k4 / vc.tau_baro_rate_s}


def _symbols(rho, Omega, V, A, C_RX, C_RY, g, vc: VerticalChannel) -> dict:
    rho, Omega, V, A = (np.asarray(x, dtype=float) for x in (rho, Omega, V, A))
    w = rho + Omega
    ns = {"__builtins__": {}}
    for i, ax in enumerate("xyz"):
        ns["rho_" + ax] = rho[..., i]
        ns["Omega_" + ax] = Omega[..., i]
        ns["w_it_" + ax] = w[..., i]
        ns["V_" + ax] = V[..., i]
        ns["A_" + ax] = A[..., i]
    ns.update(C_RX=np.asarray(C_RX, float), C_RY=np.asarray(C_RY, float),
              g0_a=np.asarray(g, float) / earth.A, tau_L=vc.tau_lag_s,
              k1=vc.k1, k2=vc.k2, k3=vc.k3, k4=vc.k4)
    return ns


def F11_at(rho, Omega, V, A, C_RX, C_RY, g, vc: VerticalChannel) -> np.ndarray:
    """F11 from explicit trajectory terms (arrays broadcast over leading sample axes).

    Parameters
    ----------
    rho, Omega : array_like (..., 3)
        Transport rate (rho_z = 0) and Earth rate in the true frame, rad/s.
    V, A : array_like (..., 3)
        Velocity (ft/s) and specific force (ft/s^2) in the true frame.
    C_RX, C_RY : array_like (...)
        Curvature terms, 1/ft.
    g : array_like (...)
        Normal gravity, ft/s^2 (g_o of Table B.1 (9,10)).
    vc : VerticalChannel

    Returns
    -------
    ndarray (..., 13, 13)
    """
    ns = _symbols(rho, Omega, V, A, C_RX, C_RY, g, vc)
    lead = np.broadcast_shapes(np.shape(ns["V_x"]), np.shape(ns["rho_x"]), np.shape(ns["C_RX"]),
                               np.shape(ns["g0_a"]))
    F = np.zeros(lead + (13, 13))
    for i, j, code in _CODE:
        F[..., i, j] = eval(code, ns)  # noqa: S307 - module-internal constant expressions
    return F


def F11(traj, k: int, vc: VerticalChannel) -> np.ndarray:
    """Table B.1 (corrected): the 13x13 general-error dynamics at trajectory sample ``k``.

    Parameters
    ----------
    traj : Trajectory
        Uses ``rho_t, Omega_t, v_t, f_t, C_RX, C_RY, g`` (docs/architecture.md).
    k : int
        Sample index.
    vc : VerticalChannel

    Returns
    -------
    ndarray (13, 13)
    """
    n = len(traj.t) if hasattr(traj, "t") else len(traj.g)
    if not (isinstance(k, (int, np.integer)) and -n <= k < n):
        raise IndexError(f"trajectory sample k={k!r} out of range for {n} samples")
    return F11_at(traj.rho_t[k], traj.Omega_t[k], traj.v_t[k], traj.f_t[k], traj.C_RX[k], traj.C_RY[k],
                  traj.g[k], vc)


def F11_series(traj, vc: VerticalChannel, ks=None) -> np.ndarray:
    """F11 at many samples at once, shape (len(ks), 13, 13) (all samples when ``ks`` is None)."""
    ks = np.arange(len(traj.g)) if ks is None else np.asarray(ks, dtype=int)
    return F11_at(traj.rho_t[ks], traj.Omega_t[ks], traj.v_t[ks], traj.f_t[ks], traj.C_RX[ks],
                  traj.C_RY[ks], traj.g[ks], vc)

"""The Litton LN-93 error-state model (thesis Ch. III, Tables A.1-A.4, A.7-A.8, B.1-B.10).

One state table (:data:`LN93_STATES`, the 93 states of Tables A.1-A.4, plus the two
accelerometer misalignments of Table A.8 that the 93-state model lacks, flagged in
:data:`EXTRA_STATES`) is the master from which every INS model of the thesis is cut by
name: :data:`INS93`, Stacey's :data:`INS72` (sec. 3.3.1), the 41-state truth
:data:`INS41` (Tables A.7-A.8) and the 20-state filter :data:`INS20` (Table A.7).

The dynamics (eq. 3.2) are described sparsely, once: :data:`F_TERMS` lists every
non-zero element outside the 13x13 general block F11 as (row state, column state,
numeric function of the trajectory, LaTeX, thesis table, printed form when corrected).
The F matrix of any subset and the book's Tables B.2-B.8 are both generated from this
list; Tables B.9-B.10 likewise from :data:`Q_TERMS`. F11 (Table B.1) and the
vertical-channel gains come from :mod:`enrs.models.ln93_core`.

Sign and error conventions (docs/notes/ins.md has the reasoning and each correction):

* an accelerometer error state is "measured minus true" specific force in the sensor (body)
  frame and enters the velocity rows 7-9 through ``C_ij = C_bt[i, j]`` with a + sign, as
  printed; a gyro error state is the *platform drift* "true minus measured" angular rate
  (the negative of the gyro's measurement error) and enters the tilt rows 4-6 with the
  printed + sign. With the phi-angle convention fixed by rows 7-9 (``C_t^p = I - [phi x]``),
  a measured-minus-true gyro error ``dw`` enters as ``-C_bt dw``: the nonlinear strapdown
  check (tests/test_strapdown.py) confirms this, and it is why the gyro states are defined
  as drift. For zero-mean random states the sign changes no covariance;
* gyro error  = b + S_g w_i + 0.5 S_Qb |w_i| + D_iii w_i^2 + misalignment + compliance;
* accel error = grad_b + S_A A_i + S_QA |A_i| + f_ii A_i^2 + f_ij A_i A_j + misalignment;
* a misalignment's sensitivity follows from its definition (sensor axis i rotated about
  axis j picks up the rate/force along the third axis); the printed signs are kept where
  the printed term has the right axis;
* trend states are random constants whose effect grows linearly with time: the
  printed ``C_11t`` is ``C_11 * t`` with t the time since the start of the trajectory.
"""

from __future__ import annotations

import csv
import hashlib
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np

from enrs.models.states import State, StateSet
from enrs.scenario import earth

__all__ = [
    "LN93_STATES",
    "EXTRA_STATES",
    "MASTER",
    "INS93",
    "INS72",
    "INS41",
    "INS20",
    "GENERAL_NAMES",
    "WHITE_NOISE_NAMES",
    "Term",
    "F_TERMS",
    "Q_TERMS",
    "LN93Params",
    "load_parameters",
    "LN93Model",
    "thesis_number",
    "partition",
    "dynamics_table",
    "noise_table",
    "DEFAULT_PARAMETERS",
    "MARKOV_NAMES",
    "horizontal_cep_ft",
    "markdown_table",
]

_DATA = Path(__file__).resolve().parents[2] / "data"
DEFAULT_PARAMETERS = _DATA / "ln93_parameters.csv"

_XYZ = "xyz"

# ---------------------------------------------------------------------------
# State registry: Tables A.1-A.4 (93 states), in the thesis' order.
# ---------------------------------------------------------------------------


def _S(num, name, symbol, unit, definition, category, table="A.1"):
    return State(name, symbol, unit, definition, f"Table {table} #{num}", category)


_rows: list[State] = []
# Table A.1 #1-13: general states (partition dx_1 of eq. 3.1)
for _i, _a in enumerate(_XYZ):
    _rows.append(
        _S(1 + _i, f"dtheta_{_a}", rf"\delta\theta_{_a}", "rad",
           f"{_a.upper()}-component of vector angle from true to computer frame", "general")
    )
for _i, _a in enumerate(_XYZ):
    _rows.append(
        _S(4 + _i, f"phi_{_a}", rf"\phi_{_a}", "rad",
           f"{_a.upper()}-component of vector angle from true to platform frame", "general")
    )
for _i, _a in enumerate(_XYZ):
    _rows.append(
        _S(7 + _i, f"dV_{_a}", rf"\delta V_{_a}", "ft/s",
           f"{_a.upper()}-component of error in computed velocity", "general")
    )
_rows += [
    _S(10, "dh", r"\delta h", "ft", "Error in vehicle altitude above reference ellipsoid", "general"),
    _S(11, "dh_L", r"\delta h_L", "ft", "Error in lagged inertial altitude", "general"),
    _S(12, "dS3", r"\delta S_3", "ft/s^2", "Error in vertical channel aiding state", "general"),
    _S(13, "dS4", r"\delta S_4", "ft/s", "Error in vertical channel aiding state", "general"),
]
# Table A.1 #14-29: exponentially correlated errors and trends (partition dx_2)
for _i, _a in enumerate(_XYZ):
    _rows.append(
        _S(14 + _i, f"b_{_a}c", rf"b_{{{_a}_c}}", "rad/s",
           f"{_a.upper()}-component of gyro correlated drift rate", "correlated")
    )
for _i, _a in enumerate(_XYZ):
    _rows.append(
        _S(17 + _i, f"grad_{_a}c", rf"\nabla_{{{_a}_c}}", "ft/s^2",
           f"{_a.upper()}-component of accelerometer and velocity quantizer correlated noise", "correlated")
    )
for _i, _a in enumerate(_XYZ):
    _rows.append(
        _S(20 + _i, f"dg_{_a}", rf"\delta g_{_a}", "ft/s^2",
           f"{_a.upper()}-component of gravity vector errors", "correlated")
    )
_rows.append(_S(23, "dh_B", r"\delta h_B", "ft", "Total baro-altimeter correlated error", "correlated"))
for _i, _a in enumerate(_XYZ):
    _rows.append(
        _S(24 + _i, f"b_{_a}t", rf"b_{{{_a}_t}}", "rad/s^2", f"{_a.upper()}-component of gyro trend", "trend")
    )
for _i, _a in enumerate(_XYZ):
    _rows.append(
        _S(27 + _i, f"grad_{_a}t", rf"\nabla_{{{_a}_t}}", "ft/s^3",
           f"{_a.upper()}-component of accelerometer trend", "trend")
    )
# Table A.2 #30-47: gyro bias errors (partition dx_3), random constants
for _i, _a in enumerate(_XYZ):
    _rows.append(
        _S(30 + _i, f"b_{_a}", rf"b_{_a}", "rad/s",
           f"{_a.upper()}-component of gyro drift rate repeatability", "gyro", "A.2")
    )
for _i, _a in enumerate(_XYZ):
    _rows.append(
        _S(33 + _i, f"Sg_{_a}", rf"S_{{g_{_a}}}", "-", f"{_a.upper()}-component of gyro scale factor error",
           "gyro", "A.2")
    )
_rows += [
    _S(36, "chi_1", r"\chi_1", "rad", "X gyro misalignment about Y-axis", "gyro", "A.2"),
    _S(37, "chi_2", r"\chi_2", "rad", "Y gyro misalignment about X-axis", "gyro", "A.2"),
    _S(38, "chi_3", r"\chi_3", "rad", "Z gyro misalignment about X-axis", "gyro", "A.2"),
    _S(39, "nu_1", r"\nu_1", "rad", "X gyro misalignment about Z-axis", "gyro", "A.2"),
    _S(40, "nu_2", r"\nu_2", "rad", "Y gyro misalignment about Z-axis", "gyro", "A.2"),
    _S(41, "nu_3", r"\nu_3", "rad", "Z gyro misalignment about Y-axis", "gyro", "A.2"),
]
for _i, _a in enumerate(_XYZ):
    _rows.append(
        _S(42 + _i, f"D_{_a * 3}", rf"D_{{{_a * 3}}}", "s/rad",
           f"{_a.upper()} gyro scale factor non-linearity", "gyro", "A.2")
    )
for _i, _a in enumerate(_XYZ):
    _rows.append(
        _S(45 + _i, f"SQb_{_a}", rf"S_{{Qb_{_a}}}", "-", f"{_a.upper()} gyro scale factor asymmetry error",
           "gyro", "A.2")
    )
# Table A.3 #48-69: accelerometer bias errors (partition dx_4), random constants
for _i, _a in enumerate(_XYZ):
    _rows.append(
        _S(48 + _i, f"grad_b{_a}", rf"\nabla_{{b_{_a}}}", "ft/s^2",
           f"{_a.upper()}-component of accelerometer bias repeatability", "accel", "A.3")
    )
for _i, _a in enumerate(_XYZ):
    _rows.append(
        _S(51 + _i, f"SA_{_a}", rf"S_{{A_{_a}}}", "-",
           f"{_a.upper()}-component of accelerometer and velocity quantizer scale factor error",
           "accel", "A.3")
    )
for _i, _a in enumerate(_XYZ):
    _rows.append(
        _S(54 + _i, f"SQA_{_a}", rf"S_{{QA_{_a}}}", "-",
           f"{_a.upper()}-component of accelerometer and velocity quantizer scale factor asymmetry",
           "accel", "A.3")
    )
_F_PAIRS = ("xx", "yy", "zz", "xy", "xz", "yx", "yz", "zx", "zy")
for _i, _p in enumerate(_F_PAIRS):
    _what = (
        "square of measured acceleration"
        if _p[0] == _p[1]
        else "products of acceleration along and orthogonal to accelerometer sensitive axis"
    )
    _rows.append(
        _S(57 + _i, f"f_{_p}", rf"f_{{{_p}}}", "s^2/ft", f"Coefficient of error proportional to {_what}",
           "accel", "A.3")
    )
_rows += [
    _S(66, "mu_1", r"\mu_1", "rad", "X accelerometer misalignment about Z-axis", "accel", "A.3"),
    _S(67, "mu_2", r"\mu_2", "rad", "Y accelerometer misalignment about Z-axis", "accel", "A.3"),
    _S(68, "mu_3", r"\mu_3", "rad", "Z accelerometer misalignment about Y-axis", "accel", "A.3"),
    _S(69, "sigma_3", r"\sigma_3", "rad", "Z accelerometer misalignment about X-axis", "accel", "A.3"),
]
# Table A.4 #70-75: thermal transients (partition dx_5), first-order Markov
for _i, _a in enumerate(_XYZ):
    _rows.append(
        _S(70 + _i, f"grad_{_a}q", rf"\nabla_{{{_a}q}}", "ft/s^2",
           f"{_a.upper()}-component of accelerometer bias thermal transient", "thermal", "A.4")
    )
for _i, _a in enumerate(_XYZ):
    _rows.append(
        _S(73 + _i, f"b_{_a}q", rf"b_{{{_a}q}}", "rad/s",
           f"{_a.upper()}-component of initial gyro drift rate bias thermal transient", "thermal", "A.4")
    )
# Table A.4 #76-93: gyro compliance F_ijk (partition dx_6), random constants. Named from
# Table B.6, which multiplies F_ijk by A_j omega_k (gyro i, specific-force axis j, rate
# axis k); Table A.4 prints garbled, repeated names for several of them.
_COMPLIANCE = (
    "xyx", "xyy", "xyz", "xzy", "xzz", "xzx",
    "yzx", "yzz", "yzy", "yxx", "yxz", "yxy",
    "zxy", "zxz", "zxx", "zyx", "zyy", "zyz",
)
_A4_PRINTED = (
    "xyz", "xyy", "xyx", "xzy", "xzz", "xxz",
    "yzz", "yzz", "yzy", "yzz", "yzz", "yzy",
    "zzy", "zxx", "zxx", "zyx", "zyy", "zyz",
)
for _i, _c in enumerate(_COMPLIANCE):
    _rows.append(
        _S(76 + _i, f"F_{_c}", rf"F_{{{_c}}}", "s^2/ft",
           f"{_c[0].upper()} gyro compliance term (error = F A_{_c[1]} w_{_c[2]})", "compliance", "A.4")
    )

#: The 93 states of Tables A.1-A.4 in the thesis' order (state number = index + 1).
LN93_STATES: tuple[State, ...] = tuple(_rows)

#: States of Table A.8 that Tables A.1-A.4 do not have (the Litton sensor frame is defined by
#: the X-Y accelerometer plane, so these two level misalignments are zero by definition there).
EXTRA_STATES: tuple[State, ...] = (
    State("sigma_1", r"\sigma_1", "rad", "X accelerometer misalignment about Y-axis",
          "Table A.8 #39 (not in Table A.3)", "accel"),
    State("sigma_2", r"\sigma_2", "rad", "Y accelerometer misalignment about X-axis",
          "Table A.8 #40 (not in Table A.3)", "accel"),
)
EXTRA_NAMES = tuple(s.name for s in EXTRA_STATES)

#: Master registry: the 93 Litton states (numbers 1-93) followed by the two extras.
MASTER = StateSet("LN93+extras", LN93_STATES + EXTRA_STATES)

#: The 93-state LN-93 truth model (Tables A.1-A.4).
INS93 = StateSet("INS93", LN93_STATES)

#: Stacey's 72-state INS with the single Litton baro state (sec. 3.3.1): states 1-72.
INS72 = StateSet("INS72", LN93_STATES[:72])

#: The 41-state truth INS, in the order of Tables A.7-A.8.
INS41_NAMES: tuple[str, ...] = (
    *(s.name for s in LN93_STATES[:13]),
    "grad_xc", "grad_yc", "grad_zc", "dg_x", "dg_y", "dg_z", "dh_B",
    "b_x", "b_y", "b_z", "Sg_x", "Sg_y", "Sg_z",
    "grad_bx", "grad_by", "grad_bz", "SA_x", "SA_y", "SA_z", "SQA_x", "SQA_y", "SQA_z",
    "mu_1", "mu_2", "mu_3", "sigma_1", "sigma_2", "sigma_3",
)
INS41 = MASTER.subset(INS41_NAMES, "INS41")

#: The 20-state filter INS (Table A.7): the first 20 states of the 41.
INS20 = MASTER.subset(INS41_NAMES[:20], "INS20")

#: The 13 general states in F11 order (Table A.1 #1-13).
GENERAL_NAMES: tuple[str, ...] = tuple(s.name for s in LN93_STATES[:13])

#: Names of the white noises of Table B.9 (gyro angle and accelerometer velocity random walk).
WHITE_NOISE_NAMES: tuple[str, ...] = tuple(f"eta_b{a}" for a in _XYZ) + tuple(f"eta_A{a}" for a in _XYZ)

_PARTITIONS = {"general": 1, "correlated": 2, "trend": 2, "gyro": 3, "accel": 4, "thermal": 5,
               "compliance": 6}


def thesis_number(name: str) -> int | None:
    """State number in Tables A.1-A.4 (1-93), or ``None`` for an extra (Table A.8) state."""
    i = MASTER.index(name)
    return i + 1 if i < len(LN93_STATES) else None


def partition(name: str) -> int:
    """Partition number i of the state (its sub-vector dx_i of eq. 3.1)."""
    return _PARTITIONS[MASTER[name].category]


# ---------------------------------------------------------------------------
# Sparse dynamics description (Tables B.2-B.8) and noise description (B.9-B.10)
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class _Ctx:
    """What a term needs besides the trajectory: the parameters and vertical-channel gains."""

    params: LN93Params
    vc: object


@dataclass(frozen=True)
class Term:
    """One non-zero element of F (or Q).

    Parameters
    ----------
    row, col : str
        State names (row ``i``, column ``j`` of the matrix).
    fn : callable
        ``fn(traj, k, ctx) -> float or ndarray``; ``k`` may be an int or an int array
        (vectorized over trajectory samples). For Q terms ``traj`` and ``k`` are unused.
    latex : str
        The element as used (LaTeX, no ``$``).
    table : str
        Thesis table ("B.4").
    printed : str
        The element as printed in the thesis when it differs from ``latex`` ("" if the same).
    status : str
        "as printed", "corrected", "interpreted" or "added".
    note : str
        Why it was corrected/interpreted/added.
    """

    row: str
    col: str
    fn: Callable
    latex: str
    table: str
    printed: str = ""
    status: str = "as printed"
    note: str = ""


def _sensor_expr(coef: float, r: int, j: int, factors: tuple[tuple[str, int], ...]):
    """Numeric function and LaTeX of ``coef * C_{r j} * prod(factors)``.

    factors: ("w", a) omega_ib along body axis a; ("aw", a) |omega_ib_a|; ("A", a) specific
    force A^B_a; ("aA", a) |A^B_a|; ("t", 0) time since the start of the trajectory.
    """

    def fn(tr, k, ctx, _f=factors):
        v = coef * tr.C_bt[k, r, j]
        for kind, a in _f:
            if kind == "w":
                v = v * tr.w_ib_b[k, a]
            elif kind == "aw":
                v = v * np.abs(tr.w_ib_b[k, a])
            elif kind == "A":
                v = v * tr.f_b[k, a]
            elif kind == "aA":
                v = v * np.abs(tr.f_b[k, a])
            elif kind == "t":
                v = v * (tr.t[k] - tr.t[0])
        return v

    lat = _latex(coef, r, j, factors)
    return fn, lat


def _latex(coef, r, j, factors):
    sgn = "-" if coef < 0 else ""
    mag = abs(coef)
    pre = "" if mag == 1 else f"{mag:g}"
    c = f"C_{{{r + 1}{j + 1}}}"
    parts = []
    # group squared factors for readability
    seen = list(factors)
    i = 0
    while i < len(seen):
        kind, a = seen[i]
        sq = i + 1 < len(seen) and seen[i + 1] == (kind, a)
        if kind == "w":
            s = rf"\omega_{{ib_{_XYZ[a]}}}"
        elif kind == "aw":
            s = rf"\lvert\omega_{{ib_{_XYZ[a]}}}\rvert "
        elif kind == "A":
            s = rf"A_{_XYZ[a]}^B"
        elif kind == "aA":
            s = rf"\lvert A_{_XYZ[a]}^B\rvert "
        else:
            s = "t"
        if sq:
            s = rf"\omega_{{ib_{_XYZ[a]}}}^2" if kind == "w" else rf"(A_{_XYZ[a]}^B)^2"
            i += 1
        parts.append(s)
        i += 1
    return sgn + pre + c + "".join(parts)


_TILT = ("phi_x", "phi_y", "phi_z")
_VEL = ("dV_x", "dV_y", "dV_z")
_w = lambda a: ("w", a)  # noqa: E731
_A = lambda a: ("A", a)  # noqa: E731

# Gyro error columns: (column state, coef, gyro axis j, factors, table, printed template, note).
# Printed templates use {r} for the true-frame row digit of C_{rj}.
_NOTE_SG = "scale factor error of gyro j multiplies the rate about its own axis, omega_ib_j"
_NOTE_MIS = ("a misalignment of gyro i about axis j couples the rate about the third axis; printed sign "
             "kept, printed rate subscript corrected")
_NOTE_D = "scale factor non-linearity of gyro j multiplies omega_ib_j squared"
_GYRO_COLS = [
    ("b_x", 1, 0, (), "B.3", "", ""),
    ("b_y", 1, 1, (), "B.3", "", ""),
    ("b_z", 1, 2, (), "B.3", "", ""),
    ("Sg_x", 1, 0, (_w(0),), "B.3", r"C_{{{r}1}}\omega_{{ib_z}}", _NOTE_SG),
    ("Sg_y", 1, 1, (_w(1),), "B.3", "", ""),
    ("Sg_z", 1, 2, (_w(2),), "B.3", r"C_{{{r}3}}\omega_{{ib_x}}", _NOTE_SG),
    ("chi_1", 1, 0, (_w(2),), "B.3", r"C_{{{r}1}}\omega_{{ib_x}}", _NOTE_MIS),
    ("chi_2", -1, 1, (_w(2),), "B.3", r"-C_{{{r}2}}\omega_{{ib_x}}", _NOTE_MIS),
    ("chi_3", 1, 2, (_w(1),), "B.3", "", ""),
    ("nu_1", -1, 0, (_w(1),), "B.3", "", ""),
    ("nu_2", 1, 1, (_w(0),), "B.3", r"C_{{{r}2}}\omega_{{ib_z}}", _NOTE_MIS),
    ("nu_3", -1, 2, (_w(0),), "B.3", r"-C_{{{r}3}}\omega_{{ib_z}}", _NOTE_MIS),
    ("D_xxx", 1, 0, (_w(0), _w(0)), "B.3", r"C_{{{r}1}}\omega_{{ib_z}}^2", _NOTE_D),
    ("D_yyy", 1, 1, (_w(1), _w(1)), "B.3", "", ""),
    ("D_zzz", 1, 2, (_w(2), _w(2)), "B.3", r"C_{{{r}3}}\omega_{{ib_x}}^2", _NOTE_D),
    ("SQb_x", 0.5, 0, (("aw", 0),), "B.3", "", ""),
    ("SQb_y", 0.5, 1, (("aw", 1),), "B.3", "", ""),
    ("SQb_z", 0.5, 2, (("aw", 2),), "B.3", "", ""),
    ("b_xc", 1, 0, (), "B.2", "", ""),
    ("b_yc", 1, 1, (), "B.2", "", ""),
    ("b_zc", 1, 2, (), "B.2", "", ""),
    ("b_xq", 1, 0, (), "B.5", "", ""),
    ("b_yq", 1, 1, (), "B.5", "", ""),
    ("b_zq", 1, 2, (), "B.5", "", ""),
]
_NOTE_TREND = ("printed C_{ij t}: read as C_ij times t (t = time since the start of the run), a drift "
               "growing linearly in time from a random-constant trend rate")
for _j, _a in enumerate(_XYZ):
    _GYRO_COLS.append((f"b_{_a}t", 1, _j, (("t", 0),), "B.2", "C_{{{r}" + str(_j + 1) + "t}}", _NOTE_TREND))
# Table B.6: compliance F_ijk multiplies A_j omega_k of gyro i.
for _c in _COMPLIANCE:
    _GYRO_COLS.append((f"F_{_c}", 1, _XYZ.index(_c[0]), (_A(_XYZ.index(_c[1])), _w(_XYZ.index(_c[2]))),
                       "B.6", "", ""))

_NOTE_ZP = ("printed A_z^{B'} (prime undefined in the thesis): read as the body-z specific force "
            "A_z^B, like every other Table B.4 entry")
_NOTE_AMIS = ("derived from the definition (accelerometer i rotated about axis j senses the specific "
              "force along the third axis; right-hand sign, as printed for mu_1, mu_2, mu_3)")
_ACC_COLS = [
    ("grad_bx", 1, 0, (), "B.4", "", ""),
    ("grad_by", 1, 1, (), "B.4", "", ""),
    ("grad_bz", 1, 2, (), "B.4", "", ""),
    ("SA_x", 1, 0, (_A(0),), "B.4", "", ""),
    ("SA_y", 1, 1, (_A(1),), "B.4", "", ""),
    ("SA_z", 1, 2, (_A(2),), "B.4", r"C_{{{r}3}}A_z^{{B'}}", _NOTE_ZP),
    ("SQA_x", 1, 0, (("aA", 0),), "B.4", "", ""),
    ("SQA_y", 1, 1, (("aA", 1),), "B.4", "", ""),
    ("SQA_z", 1, 2, (("aA", 2),), "B.4", r"C_{{{r}3}}\lvert A_z^{{B'}}\rvert ", _NOTE_ZP),
    ("f_xx", 1, 0, (_A(0), _A(0)), "B.4", "", ""),
    ("f_yy", 1, 1, (_A(1), _A(1)), "B.4", "", ""),
    ("f_zz", 1, 2, (_A(2), _A(2)), "B.4", r"C_{{{r}3}}A_z^{{B'^2}}", _NOTE_ZP),
    ("f_xy", 1, 0, (_A(0), _A(1)), "B.4", "", ""),
    ("f_xz", 1, 0, (_A(0), _A(2)), "B.4", "", ""),
    ("f_yx", 1, 1, (_A(1), _A(0)), "B.4", "", ""),
    ("f_yz", 1, 1, (_A(1), _A(2)), "B.4", "", ""),
    ("f_zx", 1, 2, (_A(0), _A(2)), "B.4", "", ""),
    ("f_zy", 1, 2, (_A(1), _A(2)), "B.4", "", ""),
    ("mu_1", 1, 0, (_A(1),), "B.4", "", ""),
    ("mu_2", -1, 1, (_A(0),), "B.4", "", ""),
    ("mu_3", 1, 2, (_A(0),), "B.4", "", ""),
    ("sigma_3", -1, 2, (_A(1),), "B.4", r"C_{{{r}3}}A_x^B", _NOTE_AMIS),
    ("sigma_1", -1, 0, (_A(2),), "B.4", "", ""),
    ("sigma_2", 1, 1, (_A(2),), "B.4", "", ""),
    ("grad_xc", 1, 0, (), "B.2", "", ""),
    ("grad_yc", 1, 1, (), "B.2", "", ""),
    ("grad_zc", 1, 2, (), "B.2", "", ""),
    ("grad_xq", 1, 0, (), "B.5", "", ""),
    ("grad_yq", 1, 1, (), "B.5", "", ""),
    ("grad_zq", 1, 2, (), "B.5", "", ""),
]
for _j, _a in enumerate(_XYZ):
    _ACC_COLS.append((f"grad_{_a}t", 1, _j, (("t", 0),), "B.2", "C_{{{r}" + str(_j + 1) + "t}}", _NOTE_TREND))

# Entries whose printed form is wrong only in some rows (row number -> printed LaTeX).
_ROW_SPECIFIC_PRINTED = {
    ("f_zy", 7): (r"C_{13}A_y^B A_x^B", "f_zy multiplies A_z A_y (printed A_y A_x in row 7 only; "
                                          "rows 8-9 print A_y A_z)"),
    ("mu_3", 7): (r"C_{13}A_y^B", "Z accelerometer about Y senses A_x (row 8 prints A_x)"),
    ("mu_3", 9): (r"C_{33}A_y^B", "Z accelerometer about Y senses A_x (row 8 prints A_x)"),
    ("f_xx", 9): (r"(9,55)\ C_{31}A_x^{B^2}", "element number printed (9,55) a second time; it is (9,57)"),
}


def _sensor_terms(rows, cols):
    out = []
    for r, row in enumerate(rows):
        rnum = MASTER.index(row) + 1
        for col, coef, j, factors, table, printed_t, note in cols:
            fn, lat = _sensor_expr(coef, r, j, factors)
            printed, status = "", "as printed"
            if printed_t:
                printed = printed_t.format(r=r + 1)
                status = "interpreted" if (note in (_NOTE_TREND, _NOTE_ZP)) else "corrected"
            if (col, rnum) in _ROW_SPECIFIC_PRINTED:
                printed, note = _ROW_SPECIFIC_PRINTED[(col, rnum)]
                status = "corrected"
            if col in EXTRA_NAMES:
                status, note = "added", "Table A.8 state absent from Tables A.3/B.4; " + _NOTE_AMIS
            out.append(Term(row, col, fn, lat, table, printed, status, note))
    return out


def _const(value_fn):
    return lambda tr, k, ctx: value_fn(ctx)


def _beta(name):
    return lambda ctx: -ctx.params.beta[name]


_F: list[Term] = []
_F += _sensor_terms(_TILT, _GYRO_COLS)
_F += _sensor_terms(_VEL, _ACC_COLS)
# Table B.2: gravity errors enter the true-frame velocity rows directly.
for _a in _XYZ:
    _F.append(Term(f"dV_{_a}", f"dg_{_a}", _const(lambda ctx: 1.0), "1", "B.2"))
# Table B.2: baro coupling of the vertical channel, (9,23) k2, (10,23) k1, (12,23) -k3,
# (13,23) k4/600, from ln93_core.baro_coupling (the gains live in ln93_vertical_channel.yaml).
for _row, _lat in (("dV_z", "k_2"), ("dh", "k_1"), ("dS3", "-k_3"), ("dS4", "k_4/600")):
    _F.append(Term(_row, "dh_B", lambda tr, k, ctx, _row=_row: _core().baro_coupling(ctx.vc)[_row], _lat,
                   "B.2"))
# Table B.7 (F22) and B.8 (F55): first-order Markov decay rates.
_B7_PRINTED = {"b_xc": r"-\beta_{b_{z_c}}", "b_zc": r"-\beta_{b_{x_c}}",
               "grad_xc": r"-\beta_{\nabla_{z_c}}", "grad_zc": r"-\beta_{\nabla_{x_c}}",
               "dh_B": r"-\beta_{\delta_{h_c}}"}
_B7_SYM = {"b_xc": r"b_{x_c}", "b_yc": r"b_{y_c}", "b_zc": r"b_{z_c}",
           "grad_xc": r"\nabla_{x_c}", "grad_yc": r"\nabla_{y_c}", "grad_zc": r"\nabla_{z_c}",
           "dg_x": r"\delta g_x", "dg_y": r"\delta g_y", "dg_z": r"\delta g_z", "dh_B": r"\delta h_B",
           "grad_xq": r"\nabla_{x_q}", "grad_yq": r"\nabla_{y_q}", "grad_zq": r"\nabla_{z_q}",
           "b_xq": r"b_{x_q}", "b_yq": r"b_{y_q}", "b_zq": r"b_{z_q}"}
MARKOV_NAMES: tuple[str, ...] = tuple(_B7_SYM)
for _n, _sym in _B7_SYM.items():
    _tab = "B.8" if _n.endswith("q") else "B.7"
    _pr = _B7_PRINTED.get(_n, "")
    if _n == "dh_B":
        _note = "baro state named delta h_B (Table A.1 #23); Table B.7 prints delta h_c, Table A.7 delta h_s"
    elif _pr:
        _note = "printed x/z subscripts of rows 14/16 and 17/19 swapped; a state decays at its own rate"
    else:
        _note = ""
    _st = "corrected" if (_pr and _n != "dh_B") else ("interpreted" if _pr else "as printed")
    _F.append(Term(_n, _n, lambda tr, k, ctx, _n=_n: _beta(_n)(ctx), rf"-\beta_{{{_sym}}}", _tab, _pr, _st,
                   _note))

#: Every non-zero element of F outside F11 (Tables B.2-B.8, corrected), for the master registry.
F_TERMS: tuple[Term, ...] = tuple(_F)

_Q: list[Term] = []
for _i, _a in enumerate(_XYZ):
    _Q.append(Term(f"phi_{_a}", f"phi_{_a}", lambda tr, k, ctx, _a=_a: ctx.params.white[f"eta_b{_a}"] ** 2,
                   rf"\sigma_{{\eta_{{b_{_a}}}}}^2", "B.9"))
for _i, _a in enumerate(_XYZ):
    _Q.append(Term(f"dV_{_a}", f"dV_{_a}", lambda tr, k, ctx, _a=_a: ctx.params.white[f"eta_A{_a}"] ** 2,
                   rf"\sigma_{{\eta_{{A_{_a}}}}}^2", "B.9"))
_B10_PRINTED = {"grad_zc": (r"(18,18)\ 2\beta_{\nabla_{z_c}}\sigma_{\nabla_{z_c}}^2",
                            "element printed (18,18) a second time; it is (19,19)")}
for _n in MARKOV_NAMES[:10]:
    _sym = _B7_SYM[_n]
    _pr, _note, _st = "", "", "as printed"
    if _n in _B10_PRINTED:
        _pr, _note = _B10_PRINTED[_n]
        _st = "corrected"
    elif _n.startswith("dg_"):
        _pr = rf"2\beta_{{\delta_{{R_{_n[-1]}}}}}\sigma_{{\delta_{{R_{_n[-1]}}}}}^2"
        _note, _st = "printed delta R (OCR): the gravity states delta g", "corrected"
    elif _n == "dh_B":
        _pr = r"2\beta_{\delta_{h_c}}\sigma_{\delta_{h_c}}^2"
        _note, _st = "baro state named delta h_B", "interpreted"
    _Q.append(Term(_n, _n, lambda tr, k, ctx, _n=_n: 2.0 * ctx.params.beta[_n] * ctx.params.sigma[_n] ** 2,
                   rf"2\beta_{{{_sym}}}\sigma_{{{_sym}}}^2", "B.10", _pr, _st, _note))

#: Every non-zero element of Q (Tables B.9-B.10, corrected).
Q_TERMS: tuple[Term, ...] = tuple(_Q)


# ---------------------------------------------------------------------------
# Parameters (data/ln93_parameters.csv)
# ---------------------------------------------------------------------------

_G = earth.G0
#: Unit of a value in the parameter file -> (factor to thesis units, thesis unit it converts to).
UNITS: Mapping[str, tuple[float, str]] = MappingProxyType({
    "rad": (1.0, "rad"),
    "arcsec": (1.0 / earth.ARCSEC_PER_RAD, "rad"),
    "arcmin": (60.0 / earth.ARCSEC_PER_RAD, "rad"),
    "ft-arc": (1.0 / earth.A, "rad"),  # an angle given as an arc on the Earth's surface (ft / a)
    "ft": (1.0, "ft"),
    "m": (earth.FT_PER_M, "ft"),
    "ft/s": (1.0, "ft/s"),
    "ft/s^2": (1.0, "ft/s^2"),
    "micro-g": (1e-6 * _G, "ft/s^2"),
    "micro-g/hr": (1e-6 * _G / 3600.0, "ft/s^3"),
    "s": (1.0, "s"),
    "hr": (3600.0, "s"),
    "-": (1.0, "-"),
    "ppm": (1e-6, "-"),
    "deg/hr": (math.pi / 180.0 / 3600.0, "rad/s"),
    "deg/hr/hr": (math.pi / 180.0 / 3600.0**2, "rad/s^2"),
    "micro-g/g^2": (1e-6 / _G, "s^2/ft"),
    "arcsec/g": (1.0 / earth.ARCSEC_PER_RAD / _G, "s^2/ft"),
    "ppm/(deg/s)": (1e-6 / (math.pi / 180.0), "s/rad"),
    "deg/sqrt(hr)": (math.pi / 180.0 / 60.0, "rad/sqrt(s)"),
    "m/s^2/sqrt(Hz)": (earth.FT_PER_M, "ft/s/sqrt(s)"),
    "micro-g/sqrt(Hz)": (1e-6 * _G, "ft/s/sqrt(s)"),
})
_WHITE_UNIT = {**{f"eta_b{a}": "rad/sqrt(s)" for a in _XYZ}, **{f"eta_A{a}": "ft/s/sqrt(s)" for a in _XYZ}}

_QUANTITIES = ("sigma0", "sigma", "tau", "white")


@dataclass(frozen=True)
class LN93Params:
    """LN-93 model parameters in thesis units (read-only mappings keyed by state name).

    Attributes
    ----------
    sigma0 : mapping
        Initial 1-sigma of each non-Markov state (P0 = sigma0^2).
    sigma : mapping
        Stationary 1-sigma of each Markov state (also its initial sigma).
    beta : mapping
        Inverse correlation time 1/tau (1/s) of each Markov state.
    white : mapping
        White-noise strengths of Table B.9 as sqrt(Q) (rad/sqrt(s), ft/s/sqrt(s)).
    source : str
        File the parameters were read from.
    digest : str
        SHA-1 of the file contents (the parameters' identity).
    dynamics_digest : str
        SHA-1 of what F and Qc read: the file's (``digest`` when not given), kept by
        :meth:`with_sigma0` (the initial sigmas of non-Markov states enter P0 only), so the
        discretizations' cache key.
    """

    sigma0: Mapping[str, float]
    sigma: Mapping[str, float]
    beta: Mapping[str, float]
    white: Mapping[str, float]
    source: str = ""
    digest: str = ""
    rows: tuple = field(default=(), repr=False)
    dynamics_digest: str = ""

    def __post_init__(self) -> None:
        if not self.dynamics_digest:
            object.__setattr__(self, "dynamics_digest", self.digest)

    def initial_sigma(self, name: str) -> float:
        """Initial 1-sigma of state ``name`` (Markov: its stationary sigma)."""
        if name in self.sigma:
            return self.sigma[name]
        return self.sigma0[name]

    def with_sigma0(self, updates: Mapping[str, float]) -> LN93Params:
        """A copy with the initial sigmas of some non-Markov states replaced (thesis units).

        For sensitivity studies. The copy gets a new ``digest`` and keeps ``dynamics_digest``:
        F and Qc do not read these sigmas (P0 does), so the original's discretizations are reused.
        """
        for n, v in updates.items():
            if n not in self.sigma0:
                raise ValueError(f"{n!r} is not a non-Markov LN-93 state with a sigma0")
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"sigma0 of {n!r} must be finite and >= 0, got {v!r}")
        new = dict(self.sigma0)
        new.update({n: float(v) for n, v in updates.items()})
        tag = hashlib.sha1((self.digest + repr(sorted(new.items()))).encode()).hexdigest()
        return LN93Params(MappingProxyType(new), self.sigma, self.beta, self.white,
                          self.source + " (modified)", tag, self.rows, self.dynamics_digest)

    def table(self):
        """The parameter file as a DataFrame (as written, with the thesis-unit value added)."""
        import pandas as pd

        return pd.DataFrame(list(self.rows),
                            columns=["name", "quantity", "value", "unit", "value_thesis_units", "source"])


def load_parameters(path: str | Path = DEFAULT_PARAMETERS) -> LN93Params:
    """Read and validate the LN-93 parameter file.

    Parameters
    ----------
    path : path-like
        CSV with columns ``name, quantity, value, unit, source`` (``#`` starts a comment line).

    Returns
    -------
    LN93Params

    Raises
    ------
    ValueError
        Unknown state/noise name, unknown quantity or unit, negative or non-finite value,
        non-positive correlation time, duplicate row, or a state without a value.
    """
    path = Path(path)
    text = path.read_text()
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    reader = csv.DictReader(lines)
    need = {"name", "quantity", "value", "unit", "source"}
    if reader.fieldnames is None or not need <= set(reader.fieldnames):
        raise ValueError(f"{path}: header must contain {sorted(need)}, got {reader.fieldnames}")
    tables: dict[str, dict[str, float]] = {q: {} for q in _QUANTITIES}
    rows = []
    for rec in reader:
        name, qty, unit = rec["name"].strip(), rec["quantity"].strip(), rec["unit"].strip()
        where = f"{path.name}: {name} {qty}"
        if qty not in _QUANTITIES:
            raise ValueError(f"{where}: unknown quantity {qty!r} (expected one of {_QUANTITIES})")
        if qty == "white":
            if name not in WHITE_NOISE_NAMES:
                raise ValueError(f"{where}: unknown white-noise name {name!r}")
        elif name not in MASTER:
            raise ValueError(f"{where}: unknown state name {name!r}")
        if unit not in UNITS:
            raise ValueError(f"{where}: unknown unit {unit!r}")
        factor, dim = UNITS[unit]
        want = "s" if qty == "tau" else (_WHITE_UNIT[name] if qty == "white" else MASTER[name].unit)
        if dim != want:
            raise ValueError(f"{where}: unit {unit!r} converts to {dim}, but {qty} of {name} is in {want}")
        try:
            value = float(rec["value"])
        except ValueError:
            raise ValueError(f"{where}: value {rec['value']!r} is not a number") from None
        if not math.isfinite(value) or value < 0:
            raise ValueError(f"{where}: value {rec['value']!r} must be finite and >= 0")
        if qty == "tau" and value <= 0:
            raise ValueError(f"{where}: correlation time {rec['value']!r} must be > 0")
        if name in tables[qty]:
            raise ValueError(f"{where}: duplicate row")
        v = value * factor
        tables[qty][name] = v
        rows.append((name, qty, value, unit, v, rec["source"].strip()))
    beta = {n: 1.0 / tau for n, tau in tables["tau"].items()}
    for n in MARKOV_NAMES:
        if n not in tables["sigma"] or n not in beta:
            raise ValueError(f"{path.name}: Markov state {n!r} needs both 'sigma' and 'tau'")
    for n in tables["sigma"]:
        if n not in MARKOV_NAMES:
            raise ValueError(f"{path.name}: {n!r} is not a Markov state; give 'sigma0', not 'sigma'")
    for n in tables["tau"]:
        if n not in MARKOV_NAMES:
            raise ValueError(f"{path.name}: {n!r} is not a Markov state; it takes no 'tau'")
    for s in MASTER:
        if s.name not in MARKOV_NAMES and s.name not in tables["sigma0"]:
            raise ValueError(f"{path.name}: state {s.name!r} has no 'sigma0'")
    for n in tables["sigma0"]:
        if n in MARKOV_NAMES:
            raise ValueError(f"{path.name}: Markov state {n!r} takes 'sigma' (stationary), not 'sigma0'")
    for n in WHITE_NOISE_NAMES:
        if n not in tables["white"]:
            raise ValueError(f"{path.name}: white noise {n!r} missing")
    ro = MappingProxyType
    return LN93Params(ro(tables["sigma0"]), ro(tables["sigma"]), ro(beta), ro(tables["white"]),
                      str(path), hashlib.sha1(text.encode()).hexdigest(), tuple(rows))


# ---------------------------------------------------------------------------
# The model
# ---------------------------------------------------------------------------


def _core():
    try:
        from enrs.models import ln93_core
    except ImportError as exc:  # pragma: no cover - depends on the other module being present
        raise ImportError("enrs.models.ln93_core (F11, VerticalChannel) is required for the LN-93 F matrix: "
                          f"{exc}") from exc
    return ln93_core


class LN93Model:
    """The LN-93 error model on any subset of :data:`MASTER` (ErrorModel contract).

    Parameters
    ----------
    states : StateSet
        The kept states (``INS93``, ``INS72``, ``INS41``, ``INS20`` or any subset of
        ``MASTER`` by name). The reduced model keeps the exact F sub-block of the kept
        states (the thesis' order reduction: dropped states are simply removed).
    params : LN93Params, optional
        Defaults to ``load_parameters()``.
    vc : VerticalChannel, optional
        Vertical-channel gains; defaults to ``ln93_core.load_vertical_channel()``.
    """

    time_invariant = False

    def __init__(self, states: StateSet = INS93, params: LN93Params | None = None, vc=None):
        missing = [n for n in states.names if n not in MASTER]
        if missing:
            raise KeyError(f"states {missing} of {states.label} are not LN-93 states")
        self.states = states
        self.params = params if params is not None else load_parameters()
        self.vc = vc if vc is not None else _core().load_vertical_channel()
        self._ctx = _Ctx(self.params, self.vc)
        names = set(states.names)
        self.terms = tuple(t for t in F_TERMS if t.row in names and t.col in names)
        self.q_terms = tuple(t for t in Q_TERMS if t.row in names)
        self._ri = np.array([states.index(t.row) for t in self.terms], dtype=int)
        self._ci = np.array([states.index(t.col) for t in self.terms], dtype=int)
        gen = [n for n in GENERAL_NAMES if n in names]
        self._gen_local = states.indices(gen)  # where they sit in this model
        self._gen_core = np.array([GENERAL_NAMES.index(n) for n in gen], dtype=int)  # where in F11
        n = len(states)
        Q = np.zeros((n, n))
        for t in self.q_terms:
            i = states.index(t.row)
            Q[i, states.index(t.col)] += t.fn(None, 0, self._ctx)
        Q.setflags(write=False)
        self._Q = Q
        P0 = np.diag([self.params.initial_sigma(s) ** 2 for s in states.names])
        P0.setflags(write=False)
        self._P0 = P0

    def __repr__(self) -> str:
        return f"LN93Model({self.states.label}, {len(self.states)} states)"

    def cache_key(self) -> tuple:
        """Hashable identity of F and Qc, the discretizations' cache key: the states, the digest of the
        parameters they read (not the initial sigmas, which enter P0 only: a sensitivity study's
        :meth:`LN93Params.with_sigma0` copy shares the original's discretization) and the
        vertical-channel gains."""
        return ("LN93Model", self.states.names, self.params.dynamics_digest, repr(self.vc))

    # --- ErrorModel contract -------------------------------------------------
    def F(self, traj, k: int) -> np.ndarray:
        """Continuous dynamics matrix (n, n) at trajectory sample ``k`` (eq. 3.2)."""
        return self.F_history(traj, np.array([int(k)]))[0]

    def Qc(self, traj=None, k: int = 0) -> np.ndarray:
        """Continuous noise strength (n, n), Tables B.9-B.10 (constant along the trajectory)."""
        return self._Q

    def P0(self) -> np.ndarray:
        """Initial covariance: diagonal, from the parameter file."""
        return self._P0

    # --- fast path -------------------------------------------------------------
    def F_history(self, traj, ks) -> np.ndarray:
        """F at each trajectory sample of ``ks``: array (len(ks), n, n), vectorized over k."""
        ks = np.asarray(ks, dtype=int)
        K, n = len(ks), len(self.states)
        out = np.zeros((K, n, n))
        if len(self._gen_local):
            f11 = _core().F11_series(traj, self.vc, ks)  # Table B.1 (corrected), (K, 13, 13)
            gl, gc = self._gen_local, self._gen_core
            out[:, gl[:, None], gl[None, :]] = f11[:, gc[:, None], gc[None, :]]
        for t, i, j in zip(self.terms, self._ri, self._ci, strict=True):
            out[:, i, j] += t.fn(traj, ks, self._ctx)
        return out


# ---------------------------------------------------------------------------
# Book tables generated from the term lists
# ---------------------------------------------------------------------------


def _elem(name: str) -> str:
    num = thesis_number(name)
    return str(num) if num is not None else MASTER[name].source.split(" (")[0].replace("Table ", "")


def dynamics_table(table: str, terms: Sequence[Term] = F_TERMS):
    """Table B.2-B.8 (``table="B.4"`` etc.) as a DataFrame generated from :data:`F_TERMS`.

    Columns: element "(i,j)" in Tables A.1-A.4 numbering (extras by their Table A.8
    number), row/col state names, the term used, the printed term when it differs,
    status and note.
    """
    import pandas as pd

    rows = []
    for t in terms:
        if t.table != table:
            continue
        rows.append({
            "element": f"({_elem(t.row)},{_elem(t.col)})",
            "row": t.row,
            "col": t.col,
            "term": f"${t.latex}$",
            "printed": f"${t.printed}$" if t.printed else "",
            "status": t.status,
            "note": t.note,
            "_r": MASTER.index(t.row),
            "_c": MASTER.index(t.col),
        })
    df = pd.DataFrame(rows)
    if len(df):
        df = df.sort_values(["_r", "_c"]).drop(columns=["_r", "_c"]).reset_index(drop=True)
    return df


def noise_table(table: str):
    """Table B.9 or B.10 as a DataFrame generated from :data:`Q_TERMS`."""
    return dynamics_table(table, Q_TERMS)


def horizontal_cep_ft(P, states: StateSet) -> np.ndarray:
    """Circular error probable (50 %) of the horizontal position error, ft.

    The position error is the arc ``a * dtheta`` (a = WGS-84 semi-major axis, a < 0.4 %
    approximation of the local radius) with the level components (a dtheta_y, -a dtheta_x).
    CEP from the 2x2 covariance by the usual approximation ``0.5887 (s1 + s2)`` of its
    principal sigmas (within about 3 % for s2/s1 > 0.2).
    """
    P = np.asarray(P)
    i = states.indices(["dtheta_x", "dtheta_y"])
    S = P[..., i[:, None], i[None, :]] * earth.A**2
    ev = np.linalg.eigvalsh(S)
    s = np.sqrt(np.clip(ev, 0.0, None))
    return 0.5887 * (s[..., 0] + s[..., 1])


def markdown_table(df, columns: Sequence[str] | None = None) -> str:
    """A DataFrame as a MyST/GitHub markdown table (LaTeX cells kept; ``|`` escaped)."""
    cols = list(columns) if columns is not None else list(df.columns)

    def cell(v) -> str:
        s = "" if v is None else str(v)
        return s.replace("|", r"\vert ").replace("\n", " ")

    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for _, row in df.iterrows():
        lines.append("| " + " | ".join(cell(row[c]) for c in cols) + " |")
    return "\n".join(lines)

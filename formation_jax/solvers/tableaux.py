"""Coefficients of the Rosenbrock (linearly implicit) methods, in the transformed form of
Hairer & Wanner, *Solving Ordinary Differential Equations II*, 2nd ed. (Springer 1996),
Sec. IV.7, (7.25)-(7.27): with W = I/(h gamma) - J and J = df/dy at (t0, y0), stage i solves

    W k_i = f(t0 + c_i h, y0 + sum_j a_ij k_j) + h d_i df/dt + sum_j (C_ij / h) k_j,

the step is y1 = y0 + sum_j m_j k_j and the error estimate sum_j e_j k_j. For the stiffly
accurate Rodas methods the last row of `a` plus k_last is the solution (m = a_s + e_s, e = e_s):
y1 is the last stage's point plus its increment, and the embedded solution is that point.
Dense output: y(t0 + theta h) = (1 - theta) y0 + theta (y1 + (1 - theta)(q_1 + theta (q_2 + theta q_3))),
q = H k (the methods' own continuous extension; Ros3P: cubic Hermite from f(t0, y0), f(t1, y1)).

Sources:
* Rodas5P -- G. Steinebach, "Construction of Rosenbrock-Wanner method Rodas5P and numerical
  benchmarks within the Julia Differential Equations package", BIT Numerical Mathematics 63
  (2023) 27: order 5, embedded order 4, stiffly accurate, L-stable, order-4 dense output.
* Rodas4 -- Hairer & Wanner (1996), Sec. IV.7, Table 7.2 (RODAS, the code rodas.f): order 4,
  embedded order 3, stiffly accurate, L-stable, order-3 dense output.
* Ros3P -- J. Lang, J. Verwer, "ROS3P -- an accurate third-order Rosenbrock solver designed for
  parabolic problems", BIT 41 (2001) 731-738: order 3, embedded order 2, A-stable (not
  L-stable: R(inf) = -0.73), no order reduction on parabolic problems.
The decimals are those of the publications (as tabulated for OrdinaryDiffEq.jl's methods of
the same names); `tests/test_rosenbrock.py` measures each method's order, so a wrong
coefficient cannot pass.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True, eq=False)
class Tableau:
    """One Rosenbrock method (module docstring): a, C (s x s, strictly lower), c, d (s),
    gamma, m and e (s: solution and error weights), H (rows of the dense output; None:
    cubic Hermite), order (of the solution; the error estimate is one lower)."""

    name: str
    gamma: float
    a: np.ndarray
    C: np.ndarray
    c: np.ndarray
    d: np.ndarray
    m: np.ndarray
    e: np.ndarray
    H: np.ndarray | None
    order: int

    @property
    def stages(self) -> int:
        return self.a.shape[0]

    def __hash__(self):
        return hash(self.name)


def _lower(rows, s):
    """A strictly lower triangular s x s matrix from its rows 2..s (lists of length i-1)."""
    out = np.zeros((s, s))
    for i, r in enumerate(rows, start=1):
        out[i, : len(r)] = r
    return out


def _stiffly_accurate(name, gamma, a_rows, C_rows, c, d, H, order):
    """A Rodas method: the solution is the last stage's point plus its increment."""
    s = len(c)
    a = _lower(a_rows, s)
    e = np.zeros(s)
    e[-1] = 1.0
    return Tableau(name, gamma, a, _lower(C_rows, s), np.asarray(c, float), np.asarray(d, float),
                   a[-1] + e, e, np.asarray(H, float), order)


_R5P_A6 = [-7.502846399306121, 2.561846144803919, -11.627539656261098, -0.18268767659942256, 0.030198172008377946]
RODAS5P = _stiffly_accurate(
    "Rodas5P",
    0.21193756319429014,
    [
        [3.0],
        [2.849394379747939, 0.45842242204463923],
        [-6.954028509809101, 2.489845061869568, -10.358996098473584],
        [2.8029986275628964, 0.5072464736228206, -0.3988312541770524, -0.04721187230404641],
        _R5P_A6,
        _R5P_A6 + [1.0],
        _R5P_A6 + [1.0, 1.0],
    ],
    [
        [-14.155112264123755],
        [-17.97296035885952, -2.859693295451294],
        [147.12150275711716, -1.41221402718213, 71.68940251302358],
        [165.43517024871676, -0.4592823456491126, 42.90938336958603, -5.961986721573306],
        [24.854864614690072, -3.0009227002832186, 47.4931110020768, 5.5814197821558125, -0.6610691825249471],
        [30.91273214028599, -3.1208243349937974, 77.79954646070892, 34.28646028294783, -19.097331116725623,
         -28.087943162872662],
        [37.80277123390563, -3.2571969029072276, 112.26918849496327, 66.9347231244047, -40.06618937091002,
         -54.66780262877968, -9.48861652309627],
    ],
    [0.0, 0.6358126895828704, 0.4095798393397535, 0.9769306725060716, 0.4288403609558664, 1.0, 1.0, 1.0],
    [0.21193756319429014, -0.42387512638858027, -0.3384627126235924, 1.8046452872882734, 2.325825639765069,
     0.0, 0.0, 0.0],
    [
        [25.948786856663858, -2.5579724845846235, 10.433815404888879, -2.3679251022685204, 0.524948541321073,
         1.1241088310450404, 0.4272876194431874, -0.17202221070155493],
        [-9.91568850695171, -0.9689944594115154, 3.0438037242978453, -24.495224566215796, 20.176138334709044,
         15.98066361424651, -6.789040303419874, -6.710236069923372],
        [11.419903575922262, 2.8879645146136994, 72.92137995996029, 80.12511834622643, -52.072871366152654,
         -59.78993625266729, -0.15582684282751913, 4.883087185713722],
    ],
    5,
)

_R4_A5 = [1.221224509226641, 6.019134481288629, 12.53708332932087, -0.6878860361058950]
RODAS4 = _stiffly_accurate(
    "Rodas4",
    0.25,
    [
        [1.544],
        [0.9466785280815826, 0.2557011698983284],
        [3.314825187068521, 2.896124015972201, 0.9986419139977817],
        _R4_A5,
        _R4_A5 + [1.0],
    ],
    [
        [-5.6688],
        [-2.430093356833875, -0.2063599157091915],
        [-0.1073529058151375, -9.594562251023355, -20.47028614809616],
        [7.496443313967647, -10.24680431464352, -33.99990352819905, 11.70890893206160],
        [8.083246795921522, -7.981132988064893, -31.52159432874371, 16.31930543123136, -6.058818238834054],
    ],
    [0.0, 0.386, 0.21, 0.63, 1.0, 1.0],
    [0.25, -0.1043, 0.1035, -0.0362, 0.0, 0.0],
    [
        [10.12623508344586, -7.487995877610167, -34.80091861555747, -7.992771707568823, 1.025137723295662, 0.0],
        [-0.6762803392801253, 6.087714651680015, 16.43084320892478, 24.76722511418386, -6.594389125716872, 0.0],
    ],
    4,
)


def _ros3p() -> Tableau:
    """Lang & Verwer (2001), Table 1, in the transformed variables of Hairer & Wanner (7.25)."""
    g = 0.5 + np.sqrt(3.0) / 6.0
    ig = 1.0 / g
    t = -ig * (2.0 - 0.5 * ig)
    C31, C32 = -ig * (1.0 - t), t
    t = ig * (2.0 / 3.0 - ig / 6.0)
    m = np.array([ig * (1.0 + t), t, ig / 3.0])
    embedded = np.array([2.113248654051871, 1.0, 0.4226497308103742])
    return Tableau(
        "Ros3P", g, _lower([[ig], [ig, 0.0]], 3), _lower([[-ig * ig], [C31, C32]], 3),
        np.array([0.0, 1.0, 1.0]), np.array([0.7886751345948129, -0.2113248654051871, -1.077350269189626]),
        m, m - embedded, None, 3,
    )


ROS3P = _ros3p()
TABLEAUX = {t.name: t for t in (RODAS5P, RODAS4, ROS3P)}

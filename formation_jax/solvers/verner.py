"""Verner's "most efficient" explicit Runge-Kutta pairs as diffrax solvers: Vern6 (6(5), 9
stages, FSAL: 8 evaluations per step) and Vern7 (7(6), 10 stages: 10 evaluations per step).

A pair advances with the higher-order solution and controls the step with the difference to
the embedded one (`b_error` = b_sol - b_embedded), as diffrax's other ERK methods do; the
step-size controller is the project's PID controller (simulate.SolverSettings). For the
smooth, non-stiff closed loops of Designs 1 and 2 a higher order takes longer steps at the
same tolerance (benchmarks/RESULTS.md, "Work-precision").

Dense output (SaveAt(ts) between steps): the cubic Hermite interpolation of diffrax
(`ThirdOrderHermitePolynomialInterpolation.from_k`) through y0, y1 and the first and last
stage derivatives k_1 = h f(t0, y0), k_s. For Vern6 the last stage is f(t1, y1) (FSAL), so
this is the exact Hermite cubic; for Vern7 the last stage is f at the embedded 6th-order
point, which differs from f(t1, y1) by O(h^7): the interpolant keeps the Hermite cubic's
O(h^4) local error. Verner's own higher-order interpolants need 6 (Vern7) or 3 (Vern6) extra
evaluations per step and are not used; a saved trajectory between steps is accurate to
O(h^4), the step endpoints (the final state) to the method's order
(tests/test_verner.py measures both).

Coefficients: J. H. Verner, "Numerically optimal Runge-Kutta pairs with interpolants",
Numerical Algorithms 53 (2010) 383-396, and the tableaux of his web collection ("Jim Verner's
refuge for Runge-Kutta pairs"): RKV65.IIIXb.Efficient (Vern6) and RKV76.IIa.Efficient (Vern7),
decimals as published there (the pairs OrdinaryDiffEq.jl names Vern6 and Vern7).
`tests/test_verner.py` measures each method's order, so a wrong coefficient cannot pass.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

import diffrax
import numpy as np

_Hermite = diffrax.ThirdOrderHermitePolynomialInterpolation


def _tableau(c, rows, b_sol, b_embedded):
    """A diffrax ButcherTableau from the nodes c_2..c_s, the rows 2..s of a (dicts stage ->
    coefficient, 1-based stages as published), the solution and the embedded weights (dicts)."""
    s = len(c) + 1

    def dense(d, n):
        out = np.zeros(n)
        for j, v in d.items():
            out[j - 1] = v
        return out

    c = np.asarray(c, dtype=float)
    b, b_hat = dense(b_sol, s), dense(b_embedded, s)
    a_lower = [dense(row, i + 1) for i, row in enumerate(rows)]
    fsal = bool(np.all(a_lower[-1] == b[:-1]) and b[-1] == 0.0)
    # Consistency in float64: the first column is c_i minus the rest of its row, the first
    # weights 1 minus the other weights. With the published decimals the row sums miss c_i by
    # ~2e-14, which the coefficients of ~200 turn into a global error floor of ~1e-11 (Vern6).
    for i, row in enumerate(a_lower):
        row[0] = c[i] - row[1:].sum()
    b[0], b_hat[0] = 1.0 - b[1:].sum(), 1.0 - b_hat[1:].sum()
    if fsal:  # the last stage is f(t1, y1): the same array as the weights
        a_lower[-1] = b[:-1].copy()
    return diffrax.ButcherTableau(c=c, b_sol=b, b_error=b - b_hat, a_lower=tuple(a_lower))


# Vern6: RKV65.IIIXb.Efficient. Stage 9 is f(t1, y1) (FSAL).
_V6_B = {1: 0.3438957868357036009278820124728322386520e-1, 4: 0.2582624555633503404659558098586120858767,
         5: 0.4209371189673537150642551514069801967032, 6: 4.405396469669310170148836816197095664891,
         7: -176.4831190242986576151740942499002125029, 8: 172.3641334014150730294022582711902413315}
VERN6_TABLEAU = _tableau(
    c=[3 / 50, 1439 / 15000, 1439 / 10000, 4973 / 10000, 389 / 400, 1999 / 2000, 1.0, 1.0],
    rows=[
        {1: 0.6e-1},
        {1: 0.1923996296296296296296296296296296296296e-1, 2: 0.7669337037037037037037037037037037037037e-1},
        {1: 0.35975e-1, 3: 0.107925},
        {1: 1.318683415233148260919747276431735612861, 3: -5.042058063628562225427761634715637693344,
         4: 4.220674648395413964508014358283902080483},
        {1: -41.87259166432751461803757780644346812905, 3: 159.4325621631374917700365669070346830453,
         4: -122.1192135650100309202516203389242140663, 5: 5.531743066200053768252631238332999150076},
        {1: -54.43015693531650433250642051294142461271, 3: 207.0672513650184644273657173866509835987,
         4: -158.6108137845899991828742424365058599469, 5: 6.991816585950242321992597280791793907096,
         6: -0.1859723106220323397765171799549294623692e-1},
        {1: -54.66374178728197680241215648050386959351, 3: 207.9528062553893734515824816699834244238,
         4: -159.2889574744995071508959805871426654216, 5: 7.018743740796944434698170760964252490817,
         6: -0.1833878590504572306472782005141738268361e-1, 7: -0.5119484997882099077875432497245168395840e-3},
        _V6_B,
    ],
    b_sol=_V6_B,
    b_embedded={1: 0.4909967648382489730906854927971225836479e-1, 4: 0.2251112229516524153401395320539875329485,
                5: 0.4694682253029562039431948525047387412553, 6: 0.8065792249988867707634161808995217981443,
                8: -0.6071194891777959797672951465256217122488, 9: 0.5686113944047569241147603178766138153594e-1},
)

# Vern7: RKV76.IIa.Efficient. Stage 10 (at c = 1) serves only the embedded 6th-order solution.
VERN7_TABLEAU = _tableau(
    c=[0.5e-2, 0.1088888888888888888888888888888888888889, 0.1633333333333333333333333333333333333333, 0.4555,
       0.6095094489978381317087004421486024949638, 0.884, 0.925, 1.0, 1.0],
    rows=[
        {1: 0.5e-2},
        {1: -1.076790123456790123456790123456790123457, 2: 1.185679012345679012345679012345679012346},
        {1: 0.4083333333333333333333333333333333333333e-1, 3: 0.1225},
        {1: 0.6389139236255726780508121615993336109954, 3: -2.455672638223656809662640566430653894211,
         4: 2.272258714598084131611828404831320283215},
        {1: -2.661577375018757131119259297861818119279, 3: 10.80451388645613769565396655365532838482,
         4: -8.353914657396199411968048547819291691541, 5: 0.8204875949566569791420417341743839209619},
        {1: 6.067741434696770992718360183877276714679, 3: -24.71127363591108579734203485290746001803,
         4: 20.42751793078889394045773111748346612697, 5: -1.906157978816647150624096784352757010879,
         6: 1.006172249242068014790040335899474187268},
        {1: 12.05467007625320299509109452892778311648, 3: -49.75478495046898932807257615331444758322,
         4: 41.14288863860467663259698416710157354209, 5: -4.461760149974004185641911603484815375051,
         6: 2.042334822239174959821717077708608543738, 7: -0.9834843665406107379530801693870224403537e-1},
        {1: 10.13814652288180787641845141981689030769, 3: -42.64113603171750214622846006736635730625,
         4: 35.76384003992257007135021178023160054034, 5: -4.348022840392907653340370296908245943710,
         6: 2.009862268377035895441943593011827554771, 7: 0.3487490460338272405953822853053145879140,
         8: -0.2714390051048312842371587140910297407572},
        {1: -45.03007203429867712435322405073769635151, 3: 187.3272437654588840752418206154201997384,
         4: -154.0288236935018690596728621034510402582, 5: 18.56465306347536233859492332958439136765,
         6: -7.141809679295078854925420496823551192821, 7: 1.308808578161378625114762706007696696508},
    ],
    b_sol={1: 0.4715561848627222170431765108838175679569e-1, 4: 0.2575056429843415189596436101037687580986,
           5: 0.2621665397741262047713863095764527711129, 6: 0.1521609265673855740323133199165117535523,
           7: 0.4939969170032484246907175893227876844296, 8: -0.2943031171403250441557244744092703429139,
           9: 0.8131747232495109999734599440136761892478e-1},
    b_embedded={1: 0.4460860660634117628731817597479197781432e-1, 4: 0.2671640378571372680509102260943837899738,
                5: 0.2201018300177293019979715776650753096323, 6: 0.2188431703143156830983120833512893824578,
                7: 0.2289871705411202883378173889763552365362, 10: 0.2029518466335628222767054793810430358554e-1},
)


class Vern6(diffrax.AbstractERK):
    """Verner's efficient 6(5) pair (module docstring): 9 stages, FSAL, cubic Hermite dense output."""

    tableau: ClassVar[diffrax.ButcherTableau] = VERN6_TABLEAU
    interpolation_cls: ClassVar[Callable[..., _Hermite]] = _Hermite.from_k

    def order(self, terms):
        return 6


class Vern7(diffrax.AbstractERK):
    """Verner's efficient 7(6) pair (module docstring): 10 stages, cubic Hermite dense output."""

    tableau: ClassVar[diffrax.ButcherTableau] = VERN7_TABLEAU
    interpolation_cls: ClassVar[Callable[..., _Hermite]] = _Hermite.from_k

    def order(self, terms):
        return 7


VERNER = {"Vern6": Vern6, "Vern7": Vern7}  # simulate.VERNER_SOLVERS

"""Every metric of the project, one name and one definition each (docs/faults.md,
"Safety metrics"; docs/sensitivity.md, "Outcome metrics"; docs/montecarlo.md):

    windows   the fault window: fault_start t_f, recovery_start t_r, the smooth window w(t),
              the report's t_after (one definition of "after the fault" for every family)
    safety    SafetySummary / summarize: hard metrics (distances, collisions, peaks after
              the fault, recoordination) reduced from the closed_loop.Observation series
              saved during the solve; pure JAX, in a batch as in a single run
    smooth    Outcomes: differentiable metrics (energies by quadrature of the solve,
              power-mean peaks); the solve that accumulates them is outcomes.py
    convergence  Convergence / converge: initial, final and largest formation and path
              errors, coordination and path-convergence times, from the same Observation
              series; pure JAX, in a batch as in a single run
    scenario  the per-design metrics (final surge speeds, largest sway, Design 2's tracking
              and estimation errors, Design 3's end-window maxima and the frame's start
              and turn): pure JAX over the states and signals at the output times, in a
              batch (from the states it saved) as in a single run
    fault_case the fault-case metrics of the thesis's Ch. 4 (error bounds after the fault,
              the saturating vessel's speeds, the failed vessel's drift, spacing errors):
              pure JAX, called by scenario's, in a batch as in a single run
    report    NumPy helpers of a single run (the solver's statistics; the faults and the
              solved part for the figures)
    table     the columns of a study or sweep table: every safety, outcome, convergence,
              per-design and fault-case metric

A single run's metrics.json holds all of them, and a study's or sweep's table the same
numbers for the same scenario (a per-vessel vector NAME as NAME_1, ..., NAME_r, a matrix
NAME_i_j). metrics.json has besides only what is not measured: the thesis's names of the
convergence metrics, the chain's own description (fault_case.echoes: which vessels fail
or are limited), config echoes and the solver's statistics.
"""

from .convergence import NAMES as CONVERGENCE_NAMES  # noqa: F401
from .convergence import Convergence, converge  # noqa: F401
from .fault_case import ground_velocity  # noqa: F401
from .report import fault_events, finite_length, solver_stats  # noqa: F401
from .safety import SUMMARY_FIELDS, SafetySummary, settle_time_after, summarize  # noqa: F401
from .smooth import NAMES as OUTCOME_NAMES  # noqa: F401
from .smooth import Outcomes  # noqa: F401
from .windows import FaultWindow, after_fault_weight, evaluation_start, fault_start, fault_window  # noqa: F401

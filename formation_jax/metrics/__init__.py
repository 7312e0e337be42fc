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
    report    NumPy report metrics of a single run on its Dataset: the fault-case metrics
              of the thesis's Ch. 4 (drift samples, spacing errors, ...)
    table     the columns of a study or sweep table: every safety, outcome, convergence
              and per-design metric

A single run's metrics.json holds all of them; a study's or sweep's table holds safety,
smooth, convergence and per-design metrics, the same numbers for the same scenario (a
per-vessel vector NAME as NAME_1, ..., NAME_r). The fault-case metrics (report) are not in
a table: they describe one case's failure (which vessel drifts where, sampled at set
times, its course range, a fitted decay rate) rather than a number per scenario.
"""

from .convergence import NAMES as CONVERGENCE_NAMES  # noqa: F401
from .convergence import Convergence, converge  # noqa: F401
from .report import (  # noqa: F401
    fault_case_metrics,
    fault_events,
    finite_length,
    first_time_below,
    ground_velocity,
    inf_norm,
    schedule_history,
    settling_time,
    solver_stats,
)
from .safety import SUMMARY_FIELDS, SafetySummary, settle_time_after, summarize  # noqa: F401
from .smooth import NAMES as OUTCOME_NAMES  # noqa: F401
from .smooth import Outcomes  # noqa: F401
from .windows import FaultWindow, after_fault_weight, evaluation_start, fault_start, fault_window  # noqa: F401

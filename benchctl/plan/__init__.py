"""The test plan: YAML -> validated, typed :class:`Plan` (see ``configs/example-plan.yaml``).

>>> from benchctl.plan import load_plan
>>> plan = load_plan("configs/static-waves-2.yaml")  # doctest: +SKIP
>>> [p.period_s for p in plan.frequencies.points]    # doctest: +SKIP

:func:`load_plan` reports every problem at once as :class:`PlanErrors` (a
:class:`benchctl.errors.PlanError`), each with file, line, key path and message.
:func:`summarize` turns a plan into what ``benchctl validate`` shows.
"""

from benchctl.plan.load import SimSectionError, SimValidator, load_plan, validate_sim_section
from benchctl.plan.model import (
    FrequencyPlan,
    FrequencyPoint,
    OscillatorConfig,
    OutputConfig,
    Plan,
    SettleConfig,
    SignalsConfig,
    StopConfig,
    Tuning,
    Watchdog,
)
from benchctl.plan.problems import PlanErrors, PlanProblem
from benchctl.plan.summary import PlanSummary, summarize

__all__ = [
    "FrequencyPlan",
    "FrequencyPoint",
    "OscillatorConfig",
    "OutputConfig",
    "Plan",
    "PlanErrors",
    "PlanProblem",
    "PlanSummary",
    "SettleConfig",
    "SignalsConfig",
    "SimSectionError",
    "SimValidator",
    "StopConfig",
    "Tuning",
    "Watchdog",
    "load_plan",
    "summarize",
    "validate_sim_section",
]

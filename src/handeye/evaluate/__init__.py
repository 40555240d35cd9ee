"""handeye.evaluate: the paper's evaluation protocols (§6), Table 1 and its plot."""

from handeye.evaluate.config import (
    CONDITIONS,
    PROTOCOLS,
    CameraShiftConfig,
    ConditionsConfig,
    EvaluationConfig,
    PushConfig,
    WithoutReplacementConfig,
    WithReplacementConfig,
    evaluation_config,
)
from handeye.evaluate.evaluation import EvaluationResult, evaluate
from handeye.evaluate.protocols import (
    AttemptResult,
    Job,
    Outcome,
    Rate,
    Session,
    failure_rates,
    plan_sessions,
    run_session,
)
from handeye.evaluate.report import bar_plot, csv_table, markdown_table
from handeye.evaluate.stats import wilson_interval

__all__ = [
    "CONDITIONS",
    "PROTOCOLS",
    "AttemptResult",
    "CameraShiftConfig",
    "ConditionsConfig",
    "EvaluationConfig",
    "EvaluationResult",
    "Job",
    "Outcome",
    "PushConfig",
    "Rate",
    "Session",
    "WithReplacementConfig",
    "WithoutReplacementConfig",
    "bar_plot",
    "csv_table",
    "evaluate",
    "evaluation_config",
    "failure_rates",
    "markdown_table",
    "plan_sessions",
    "run_session",
    "wilson_interval",
]

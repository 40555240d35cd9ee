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
from handeye.evaluate.report import (
    Difference,
    bar_plot,
    comparison_table,
    csv_table,
    differences,
    markdown_table,
)
from handeye.evaluate.stats import newcombe_interval, wilson_interval

__all__ = [
    "CONDITIONS",
    "PROTOCOLS",
    "AttemptResult",
    "CameraShiftConfig",
    "ConditionsConfig",
    "Difference",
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
    "comparison_table",
    "csv_table",
    "differences",
    "evaluate",
    "evaluation_config",
    "failure_rates",
    "markdown_table",
    "newcombe_interval",
    "plan_sessions",
    "run_session",
    "wilson_interval",
]

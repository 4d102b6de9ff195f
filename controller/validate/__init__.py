"""Batch validation: many attitude logs x rigs, each replayed through the whole simulated stack on
the virtual clock (or planned only), judged against thresholds, run in this process, on local
worker processes or on a Dask cluster, gathered into JUnit XML, Markdown and JSON. The package's
public names; the work is in its modules (cases, run, engines, verdict, batch, outputs)."""
from controller.validate.batch import DEFAULT_CASE_TIMEOUT_S, CaseResult, Validation, validate
from controller.validate.cases import AUTO_SPEED, Case, LogOptions, ValidateError, find_logs, make_cases
from controller.validate.engines import LOCAL, MAX_TRIES, local_jobs, open_engine
from controller.validate.outputs import case_line, json_object, junit_xml, markdown_summary, write_case_dir
from controller.validate.run import CaseRun, run_case
from controller.validate.verdict import (ERROR, FAIL, MACHINE_FIGURES, PASS, THRESHOLD_FIGURES, Breach, Thresholds,
                                         judge)

__all__ = [
    "validate", "Validation", "CaseResult", "DEFAULT_CASE_TIMEOUT_S",
    "Case", "LogOptions", "ValidateError", "find_logs", "make_cases", "AUTO_SPEED",
    "open_engine", "local_jobs", "LOCAL", "MAX_TRIES",
    "junit_xml", "markdown_summary", "json_object", "case_line", "write_case_dir",
    "run_case", "CaseRun",
    "Thresholds", "Breach", "judge", "THRESHOLD_FIGURES", "MACHINE_FIGURES", "PASS", "FAIL", "ERROR",
]

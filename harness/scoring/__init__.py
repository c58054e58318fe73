"""Scoring a run against the emulator's truth, streamed one major frame at a time."""
from harness.scoring.scorer import Derived, Scorer, ScoringSetup
from harness.scoring.summary import BREAKING_EVENTS, CriterionResult, Summary, evaluate, json_safe

__all__ = ["BREAKING_EVENTS", "CriterionResult", "Derived", "Scorer", "ScoringSetup", "Summary", "evaluate",
           "json_safe"]

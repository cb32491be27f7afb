"""On-board control: the method's fuzzy path-tracking controller and the route tracker that uses it."""

from robot_agent.control.fuzzy import (
    RULE_TABLE,
    TERM_LABELS,
    FastFuzzyController,
    FuzzyConfig,
    agreement,
    agreement_inputs,
    build_skfuzzy_controller,
    build_skfuzzy_system,
    skfuzzy_decide,
    skfuzzy_decide_batch,
)

__all__ = [
    "RULE_TABLE",
    "TERM_LABELS",
    "FastFuzzyController",
    "FuzzyConfig",
    "agreement",
    "agreement_inputs",
    "build_skfuzzy_controller",
    "build_skfuzzy_system",
    "skfuzzy_decide",
    "skfuzzy_decide_batch",
]

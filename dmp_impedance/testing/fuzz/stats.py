"""Counts and violations of a fuzz campaign."""
from __future__ import annotations

from collections import Counter, defaultdict
from dataclasses import dataclass, field
from typing import Any



# =========================================================================== statistics
@dataclass
class Stats:
    topic_cases: Counter = field(default_factory=Counter)          # topic -> messages sent
    confused_cases: Counter = field(default_factory=Counter)
    param_tried: Counter = field(default_factory=Counter)          # "node/param" -> cases
    param_accepted: Counter = field(default_factory=Counter)
    param_rejected: Counter = field(default_factory=Counter)
    param_no_reason: list = field(default_factory=list)            # rejections without a reason
    param_reasons: dict = field(default_factory=dict)              # "node/param" -> sample reasons
    param_accepted_samples: dict = field(default_factory=dict)     # "node/param" -> accepted labels
    service_failures: list = field(default_factory=list)
    startup_cases: list = field(default_factory=list)              # (node, args, rc, first error line)
    monitored: Counter = field(default_factory=Counter)            # what the monitor judged
    violations: list = field(default_factory=list)
    rejection_lines: dict = field(default_factory=dict)            # node -> 'rejected' lines in its log
    recovery: dict = field(default_factory=dict)
    exit_codes: dict = field(default_factory=dict)

    def violation(self, text: str) -> None:
        if len(self.violations) < 200:
            self.violations.append(text)

    def summary(self) -> dict[str, Any]:
        per_node: dict[str, dict[str, int]] = defaultdict(lambda: {"tried": 0, "accepted": 0, "rejected": 0})
        for key, n in self.param_tried.items():
            node = key.split("/")[0]
            per_node[node]["tried"] += n
            per_node[node]["accepted"] += self.param_accepted[key]
            per_node[node]["rejected"] += self.param_rejected[key]
        return {
            "topic_cases": dict(self.topic_cases), "topic_cases_total": sum(self.topic_cases.values()),
            "type_confusion_cases": dict(self.confused_cases),
            "param_cases_total": sum(self.param_tried.values()), "param_cases_per_node": dict(per_node),
            "params_fuzzed": len(self.param_tried),
            "param_cases": {k: [self.param_tried[k], self.param_accepted[k], self.param_rejected[k]]
                            for k in sorted(self.param_tried)},
            "param_rejections_without_reason": self.param_no_reason,
            "param_reason_samples": self.param_reasons,
            "param_accepted_samples": self.param_accepted_samples,
            "service_failures": self.service_failures,
            "startup_cases": self.startup_cases, "startup_cases_total": len(self.startup_cases),
            "monitored": dict(self.monitored), "violations": self.violations,
            "rejection_lines": self.rejection_lines, "recovery": self.recovery, "exit_codes": self.exit_codes,
        }



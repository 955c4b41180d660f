"""The evaluation protocol: a fixed, named scenario suite, the same episodes for every policy, and
the metrics that answer "how do these policies trade tracking against winding wear?".

- :mod:`~train.evaluation.scenarios` — the suite (the paper's Fig. 2 and Fig. 3 at three ``Q1``,
  20 held-out episodes)
- :mod:`~train.evaluation.policies` — which policies (analytic by name, trained agents as loaded
  by the caller) and their adapters to the engine
- :mod:`~train.evaluation.rollout` — the one rollout engine (batched, same episodes for all)
- :mod:`~train.evaluation.metrics` — per-episode metrics and their summaries
- :mod:`~train.evaluation.protocol` — :func:`evaluate`: every policy on every scenario
- :mod:`~train.evaluation.results` — CSV/JSON files and the terminal tables
- :mod:`~train.evaluation.plots` — trajectory plots
"""

from .metrics import METRICS, SUMMARY_METRICS, episode_metrics, ratio, summarise
from .policies import ANALYTIC, Agent, AnalyticRows, PolicyEntry, make_policies
from .protocol import evaluate, scenario_configs
from .results import print_tables, write_results
from .rollout import Episode, simulate
from .scenarios import SUITES, Scenario, cap_horizon, select_scenarios, suite

__all__ = [
    "ANALYTIC",
    "METRICS",
    "SUITES",
    "SUMMARY_METRICS",
    "Agent",
    "AnalyticRows",
    "Episode",
    "PolicyEntry",
    "Scenario",
    "cap_horizon",
    "episode_metrics",
    "evaluate",
    "make_policies",
    "print_tables",
    "ratio",
    "scenario_configs",
    "select_scenarios",
    "simulate",
    "suite",
    "summarise",
    "write_results",
]

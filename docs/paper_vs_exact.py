"""Where the paper's recursion loses against the exact optimum (README, "The paper's recursion
against the exact optimum").

    python docs/paper_vs_exact.py            # Fig. 2 and Fig. 3 scenarios, Q1 ∈ {1e2, 1e8, 1e9}

For each scenario it evaluates, in the environment (the full ZOH model, B2 included), three
designs: the exact LQT, the paper's recursion (33)-(39), and the exact LQT of the paper's model
form (3), i.e. with the input's heating within a sample, B2, set to zero in the design (the
costate of d is kept). If the last two cost the same, the gap is due to B2, not to the costate
of d that the paper's Hamiltonian omits.
"""

from __future__ import annotations

import functools
import types

import numpy as np

from controllers import exact_design, paper_design
from controllers.exact import lq_design
from controllers.problem import augmented_lq
from ema_env.config import make_config
from train.evaluation import AnalyticRows, episode_metrics, simulate, suite


class FixedDesign:
    """A design source for :class:`train.evaluation.AnalyticRows`: ``design(reference)`` from a function."""

    def __init__(self, fn):
        self.fn = fn

    def design(self, ref):
        return self.fn(ref)


def main() -> None:
    print(f"{'scenario':14s} {'J_exact':>12s} {'paper/exact':>12s} {'exact(B2=0)/exact':>18s}")
    for sc in suite("fig2") + suite("fig3"):
        cfg = make_config(**sc.env_kwargs)
        m, w = cfg.model, cfg.weights
        no_b2 = types.SimpleNamespace(A=m.A, B=np.vstack([m.B1, [[0.0]]]), C=m.C, E=m.E, B2=np.zeros((1, 1)))
        lq_no_b2 = augmented_lq(no_b2, w)
        designs = [
            FixedDesign(functools.partial(exact_design, m, w)),
            FixedDesign(functools.partial(paper_design, m, w)),
            FixedDesign(functools.partial(lq_design, lq_no_b2)),
        ]
        episodes = simulate(cfg, sc.seed, [AnalyticRows(designs, cfg)])
        J = [episode_metrics(ep, cfg)["J"] for ep in episodes]
        print(f"{sc.name:14s} {J[0]:12.6g} {J[1] / J[0]:12.6f} {J[2] / J[0]:18.6f}")


if __name__ == "__main__":
    main()

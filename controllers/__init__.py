"""The paper's degradation-tolerant LQR/LQT, the exact optimum, infinite-horizon, causal and
classical variants, and :class:`LQTPolicy`, which runs any of them as an SB3-style policy.

    from controllers import LQTPolicy, solve_dare
    pol = LQTPolicy(env, method="exact")     # "exact" | "paper" | "causal" | "classical"
    action, _ = pol.predict(obs, state=None, episode_start=np.array([True]), deterministic=True)
    P, K = solve_dare(A, B, Q, R, S=None)    # u = -K x; raises if no accurate stabilising solution
"""

from .causal import DEFAULT_GAMMA, causal_gain, shift_generator
from .dare import DAREError, DAREInfo, dare_residual, solve_dare
from .exact import (
    classical_design,
    exact_design,
    lq_design,
    optimal_cost,
    riccati_gains,
    steady_state_design,
    steady_state_lq_design,
)
from .law import FeedbackLaw, LQDesign, affine_feedback
from .paper import paper_design, paper_steady_state, paper_steady_state_design
from .policy import HORIZONS, METHODS, LQTPolicy
from .problem import AugmentedLQ, augmented_lq, plant_lq, tracking_terms

__all__ = [
    "DEFAULT_GAMMA",
    "HORIZONS",
    "METHODS",
    "AugmentedLQ",
    "DAREError",
    "DAREInfo",
    "FeedbackLaw",
    "LQDesign",
    "LQTPolicy",
    "affine_feedback",
    "augmented_lq",
    "causal_gain",
    "classical_design",
    "dare_residual",
    "exact_design",
    "lq_design",
    "optimal_cost",
    "paper_design",
    "paper_steady_state",
    "paper_steady_state_design",
    "plant_lq",
    "riccati_gains",
    "shift_generator",
    "solve_dare",
    "steady_state_design",
    "steady_state_lq_design",
    "tracking_terms",
]

"""The paper's degradation-tolerant LQR/LQT, the exact optimum, infinite-horizon, causal and
classical variants, and :class:`LQTPolicy`, which runs any of them as an SB3-style policy; the
certified optimum of either thermal model (:func:`solve_optimal`), a degradation-aware MPC
(:class:`MPCPolicy`), Kalman filters and the LQG on noisy outputs.

    from controllers import LQTPolicy, solve_dare
    pol = LQTPolicy(env, method="exact")     # "exact" | "paper" | "causal" | "classical"
    action, _ = pol.predict(obs, state=None, episode_start=np.array([True]), deterministic=True)
    P, K = solve_dare(A, B, Q, R, S=None)    # u = -K x; raises if no accurate stabilising solution
    res = solve_optimal(env)                 # certified lower bound, plan's cost, gap, plan
    mpc = MPCPolicy(env, horizon=50)         # SB3 predict, like LQTPolicy
"""

from .causal import DEFAULT_GAMMA, causal_gain, shift_generator
from .dare import DAREError, DAREInfo, dare_residual, solve_dare
from .estimation import (
    KalmanFilter,
    NoiseModel,
    NotDetectableError,
    SensorModel,
    output_matrix,
    steady_state_kalman,
)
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
from .lqg import LQGController
from .mpc import MPCController, MPCPolicy
from .optimal import OptimalControlError, OptimalResult, solve_optimal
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
    "KalmanFilter",
    "LQGController",
    "MPCController",
    "MPCPolicy",
    "NoiseModel",
    "NotDetectableError",
    "OptimalControlError",
    "OptimalResult",
    "SensorModel",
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
    "output_matrix",
    "paper_design",
    "paper_steady_state",
    "paper_steady_state_design",
    "plant_lq",
    "riccati_gains",
    "shift_generator",
    "solve_dare",
    "solve_optimal",
    "steady_state_design",
    "steady_state_kalman",
    "steady_state_lq_design",
    "tracking_terms",
]

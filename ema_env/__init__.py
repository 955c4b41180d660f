"""EMADegradation: an electro-mechanical actuator whose winding heats as it works.

Importing this package registers ``EMADegradation-v0`` with Gymnasium::

    import gymnasium as gym
    import ema_env
    env = gym.make("EMADegradation-v0", Q1=1e8, reference="constant", episode_steps=3000)
"""

from gymnasium.envs.registration import register, registry

from .config import EnvConfig, make_config
from .cost import CostWeights, make_weights, stage_utility, terminal_cost
from .envs import EMADegradationEnv
from .insulation import InsulationModel, ageing_increment
from .model import EMAModel
from .params import EMAParameters
from .references import REFERENCE_NAMES
from .version import project_version

__version__ = project_version()

ENV_ID = "EMADegradation-v0"

if ENV_ID not in registry:
    register(
        id=ENV_ID,
        entry_point="ema_env.envs.ema_degradation:EMADegradationEnv",
        vector_entry_point="ema_env.envs.ema_degradation_vector:EMADegradationVectorEnv",
    )

__all__ = [
    "ENV_ID",
    "CostWeights",
    "EMADegradationEnv",
    "EMAModel",
    "EMAParameters",
    "EnvConfig",
    "InsulationModel",
    "REFERENCE_NAMES",
    "ageing_increment",
    "make_config",
    "make_weights",
    "stage_utility",
    "terminal_cost",
]

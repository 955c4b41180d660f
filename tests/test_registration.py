"""Registration: importing ema_env registers the id; the module-qualified id needs no import."""

import subprocess
import sys


def test_module_qualified_id_works_without_import():
    code = (
        "import sys, gymnasium as gym\n"
        "assert 'ema_env' not in sys.modules\n"
        "env = gym.make('ema_env:EMADegradation-v0', episode_steps=5)\n"
        "obs, _ = env.reset(seed=0)\n"
        "print(type(env.unwrapped).__name__, obs.shape)\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["EMADegradationEnv", "(7,)"]


def test_import_registers_env_and_vector_entry_point():
    import gymnasium as gym

    import ema_env

    spec = gym.spec(ema_env.ENV_ID)
    assert spec.entry_point == "ema_env.envs.ema_degradation:EMADegradationEnv"
    assert spec.vector_entry_point == "ema_env.envs.ema_degradation_vector:EMADegradationVectorEnv"
    venv = gym.make_vec(ema_env.ENV_ID, num_envs=3, vectorization_mode="vector_entry_point")
    assert type(venv).__name__ == "EMADegradationVectorEnv" and venv.num_envs == 3

"""Training, evaluation and export of PPMC policies; importing it registers ``ppmc/Clover-v0``."""

from gymnasium.envs.registration import register, registry

ENV_ID = "ppmc/Clover-v0"

if ENV_ID not in registry:
    register(id=ENV_ID, entry_point="trainer.env:CloverPpmcEnv")

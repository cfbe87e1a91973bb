"""LeRobot plugin entry of lerobot-dfx's tasks.

LeRobot's CLIs import installed distributions named `lerobot_env_*` before parsing their arguments; importing this
module registers lerobot-dfx's tasks as `EnvConfig` types (`--env.type=two_route`, `robomimic_lift`, ...), built by
lerobot_dfx.envs.lerobot_env_types. Without it, import that module yourself before parsing LeRobot's configs.
"""

import lerobot_dfx.envs.lerobot_env_types  # noqa: F401  (registers the env types)

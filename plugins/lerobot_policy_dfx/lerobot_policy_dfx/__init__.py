"""LeRobot plugin entry of lerobot-dfx.

LeRobot's CLIs import installed distributions named `lerobot_policy_*` before parsing their arguments; importing
this module registers lerobot-dfx's policy types with `PreTrainedConfig`: `dfx_finetuned` (a frozen base plus the
DSRL-NA / ResFiT actor of `lerobot-dfx finetune`) and `dfx_flow` (the flow-matching base). Without it, pass
`--policy.discover_packages_path=lerobot_dfx.policies.dfx_finetuned` to LeRobot's CLIs.
"""

import lerobot_dfx.policies.dfx_finetuned  # noqa: F401  (registers dfx_finetuned and dfx_flow)

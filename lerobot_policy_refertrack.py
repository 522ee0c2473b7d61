"""Discovery shim: LeRobot's CLIs import distributions named ``lerobot_policy_*`` by that name."""

import lerobot_refertrack  # noqa: F401  (registers the policy, env and robot configs)

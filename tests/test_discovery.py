"""LeRobot's CLIs find the plugin by its distribution name, with no flag."""

import subprocess
import sys


def test_lerobot_discovery_registers_policy_and_env():
    code = (
        "from lerobot.utils.import_utils import register_third_party_plugins\n"
        "from lerobot.configs.policies import PreTrainedConfig\n"
        "from lerobot.envs.configs import EnvConfig\n"
        "assert 'refertrack' not in PreTrainedConfig.get_known_choices()\n"
        "register_third_party_plugins()\n"
        "print('refertrack' in PreTrainedConfig.get_known_choices(), 'evt_track' in EnvConfig.get_known_choices())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "True True"

"""The ReferTrack policy room: importing it registers the ``refertrack`` config, policy and processor steps."""

from lerobot_refertrack.policy.configuration_refertrack import RefertrackConfig
from lerobot_refertrack.policy.modeling_refertrack import RefertrackPolicy
from lerobot_refertrack.policy.processor_refertrack import make_refertrack_pre_post_processors

__all__ = ["RefertrackConfig", "RefertrackPolicy", "make_refertrack_pre_post_processors"]

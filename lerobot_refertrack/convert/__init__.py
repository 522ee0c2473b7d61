"""``refertrack-convert``: the released ReferTrack checkpoint (``hjyeee/ReferTrack-Qwen3-4B``) as a LeRobot one.

``keymap.py`` maps the reference's state-dict keys onto the ``paper`` preset's modules; ``cli.py`` reads the pickle
with ``torch.load(weights_only=True)``, checks every key and shape against the policy built from the config, and writes
a LeRobot checkpoint folder (safetensors, config, processors, model card) without the vision encoders.
"""

from lerobot_refertrack.convert.keymap import ConversionError, map_state_dict

__all__ = ["ConversionError", "map_state_dict"]

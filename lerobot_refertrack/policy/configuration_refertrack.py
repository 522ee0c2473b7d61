"""RefertrackConfig: every number of ReferTrack as a documented field, defaulting to the paper's production setup.

``preset="paper"`` (default) is the real-size model: Qwen3-4B, SigLIP so400m + DINO, H=31, K=20, M=8.
``preset="tiny"`` (``--policy.preset=tiny``) is a from-scratch model that trains on a 2-core CPU. The fields a preset
decides default to None ("unset"); ``__post_init__`` fills each unset one from ``PAPER_DEFAULTS`` or ``TINY_OVERRIDES``,
so a field set explicitly always wins (``--policy.preset=tiny --policy.catalog_appearance=none`` works) and the result
round-trips through ``config.json`` (after the first ``__post_init__`` nothing is unset).

Switches that are ours, beyond the paper (off in the paper preset, on in tiny; see FEASIBILITY.md):
``catalog_appearance="roi"``, ``refer_readout="pointer"`` and ``aux_attribute_loss_weight > 0``.

The paper preset is weight-compatible with the released checkpoint (``hjyeee/ReferTrack-Qwen3-4B``, converted with
``refertrack-convert``): its reference switches (``token_vocabulary``, ``indicator_mlp_norm``, ``catalog_null_box``,
``position_ids``, ``time_index``, ``vision_fusion``, ``frame_padding``, ``resize_mode``, ``history_box_padding``,
``waypoint_steps``, ``waypoint_scale``) follow ../shared/docs/REFERENCE_MODEL.md. The tiny preset keeps our earlier
choices for each of them, so what the tests and the demo train is unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from lerobot.configs import FeatureType, NormalizationMode, PolicyFeature, PreTrainedConfig
from lerobot.optim import AdamWConfig, OptimizerConfig
from lerobot.optim.schedulers import CosineDecayWithWarmupSchedulerConfig

from lerobot_refertrack import schema
from lerobot_refertrack.avoid import SteerConfig
from lerobot_refertrack.perception.detector import check_detector_spec
from lerobot_refertrack.perception.floor import FloorScanConfig
from lerobot_refertrack.policy.motion_prior import MotionPrior
from lerobot_refertrack.policy.tokenizer import default_tiny_vocab
from lerobot_refertrack.stall import StallRecoveryConfig

FEATURE_ROW_KEY = "observation.feature_row"  # (1,) int64 in a feature-cache dataset: the frame's row in the cache

PRESETS = ("paper", "tiny")
VISION_BACKBONES = ("hf", "cnn")
CATALOG_APPEARANCES = ("none", "roi")
REFER_READOUTS = ("token", "pointer")
STAGES = (1, 2)
DTYPES = ("float32", "bfloat16", "float16")
WAYPOINT_LOSS_REDUCTIONS = ("sum_axes", "mean")
NEW_TOKEN_INITS = ("mean", "keep")
BASE_WEIGHTS = ("pretrained", "random")
TOKEN_VOCABULARIES = ("reference", "ours")
POSITION_IDS = ("sequential", "from_mask")
TIME_INDICES = ("raw", "normalized")
VISION_FUSIONS = ("dino_siglip", "siglip_dino")
FRAME_PADDINGS = ("center", "corner")
RESIZE_MODES = ("bicubic", "bilinear")
HISTORY_BOX_PADDINGS = ("earliest", "zero")
TVBI_BOXES = ("referred", "ground_truth")
REFER_FROM = ("model", "ground_truth")  # RefertrackConfig.refer_from
REFER_HOLDS = ("off", "track", "motion")  # RefertrackConfig.refer_hold
OVERRIDE_SCOPES = ("referral", "plan")  # RefertrackConfig.refer_override_scope
# the kinds of wrong referral refer_from='ground_truth' corrects (RefertrackConfig.refer_fix, "+"-joined):
# <NO_EXIST> while the target is in a row, another row while it is in one, a row while it is in none
REFER_ERRORS = ("declined", "other_shown", "other_hidden")
REFER_CENTRE_MODES = ("add", "replace")  # RefertrackConfig.refer_centre_mode
STEER_FREE_SPACE = ("off", "predicted", "floor", "ground_truth")  # RefertrackConfig.steer_free_space
DINO_FAMILIES = ("dinov2", "dinov3")
REFERENCE_WAYPOINT_STEPS = (0, 1, 2, 3, 5, 6, 7, 8)  # the reference keeps 8 of the 9 poses 0..8: origin, step 4 skipped

PAPER_DEFAULTS: dict[str, object] = {
    "llm_name_or_path": "Qwen/Qwen3-4B",
    "siglip_name_or_path": "google/siglip-so400m-patch14-384",
    "dino_name_or_path": "facebook/dinov3-vits16-pretrain-lvd1689m",
    "vision_backbone": "hf",
    "freeze_vision_encoders": True,
    "history_encoder_grad": True,
    "model_dtype": "bfloat16",
    "dtype": "bfloat16",
    "image_size": 384,
    "history_len": 32,  # the paper's H = 31 history frames, plus the current one
    "num_slots": 20,
    "max_instruction_tokens": 64,
    "catalog_appearance": "none",
    "refer_readout": "token",
    "aux_attribute_loss_weight": 0.0,
    "state_input": False,
    "answer_box": False,
    "history_dropout": 0.0,
    "lr_llm": 2e-5,
    "lr_new": 1e-4,
    "lr_head": 2e-4,
    "scheduler_warmup_steps": 500,
    "scheduler_decay_steps": 20000,
    "token_vocabulary": "reference",
    "indicator_mlp_norm": True,
    "catalog_null_box": True,
    "position_ids": "sequential",
    "time_index": "raw",
    "vision_fusion": "dino_siglip",
    "frame_padding": "center",
    "resize_mode": "bicubic",
    "history_box_padding": "earliest",
    "waypoint_steps": REFERENCE_WAYPOINT_STEPS,
    "waypoint_scale": (0.8, 0.8, 1.572),  # the reference's simulator agent (alpha_xy, alpha_xy, alpha_yaw)
}

# The tiny preset: the values of the unset preset fields. Encoder: `refertrack-bench policy --probe-encoders 150`
# (one seed, 2 shared CPU cores) had the CNN and the tiny SigLIP+DINO pair at the same speed (19-20 samples/s) and
# close learning curves (both ~93-96% at 50 s); the CNN ended higher and steadier (99.2% vs 87.5% at 150 s), so it is
# the default; `--policy.vision_backbone=hf` runs the tiny ViT pair through the real loading code instead.
TINY_OVERRIDES: dict[str, object] = {
    "llm_name_or_path": "",
    "siglip_name_or_path": "",
    "dino_name_or_path": "",
    "vision_backbone": "cnn",
    "freeze_vision_encoders": False,
    "history_encoder_grad": False,
    "model_dtype": "float32",
    "dtype": "float32",
    "image_size": 128,
    "history_len": 8,
    "num_slots": 8,
    "max_instruction_tokens": 40,  # the longest simulated Refer-QA question is 33 (tests/test_configs.py)
    "catalog_appearance": "roi",
    "refer_readout": "pointer",
    "aux_attribute_loss_weight": 1.0,
    "state_input": True,
    "answer_box": True,
    "history_dropout": 0.3,
    "lr_llm": 1e-3,
    "lr_new": 1e-3,
    "lr_head": 1e-3,
    "scheduler_warmup_steps": 50,
    "scheduler_decay_steps": 5000,
    # our earlier choices, kept for the tiny preset (what the tests and the demo train)
    "token_vocabulary": "ours",
    "indicator_mlp_norm": False,
    "catalog_null_box": False,
    "position_ids": "from_mask",
    "time_index": "normalized",
    "vision_fusion": "siglip_dino",
    "frame_padding": "corner",
    "resize_mode": "bilinear",
    "history_box_padding": "zero",
    "waypoint_steps": None,  # None = 1..M (waypoint j is the pose after j+1 commands)
    "waypoint_scale": (2.0, 1.0, 1.6),
}


@OptimizerConfig.register_subclass("refertrack_adamw")
@dataclass
class RefertrackAdamWConfig(AdamWConfig):
    """LeRobot's AdamW with torch's ``fused`` switch (None = torch's default, foreach)."""

    fused: bool | None = None


def _positive_weights(values: tuple[float, ...], n: int) -> tuple[float, ...] | None:
    """``values`` as floats when they are ``n`` finite numbers > 0 (loss weights per axis or per waypoint), else
    None."""
    weights = tuple(float(v) for v in values)
    return weights if len(weights) == n and all(math.isfinite(v) and v > 0 for v in weights) else None


def _int_at_least(value: object, low: int) -> bool:
    """``value`` is an integer (not a bool) >= ``low``."""
    return isinstance(value, int) and not isinstance(value, bool) and value >= low


@PreTrainedConfig.register_subclass("refertrack")
@dataclass
class RefertrackConfig(PreTrainedConfig):
    """ReferTrack: refer to the target in a catalog of detections with one token, then decode M waypoints."""

    preset: str = "paper"  # "paper" (real size, the defaults below) or "tiny" (CPU, from scratch, see TINY_OVERRIDES)

    # --- models (empty id = build a tiny one from the tiny_* fields, nothing downloaded) ---
    llm_name_or_path: str | None = None  # Qwen3ForCausalLM hub id or local dir [paper: "Qwen/Qwen3-4B"]
    tokenizer_name: str = ""  # tokenizer id or dir; empty = the LLM's (real) or the offline word-level one (tiny)
    tiny_vocab: list[str] | None = None  # word list of the offline tokenizer; filled from data/tiny_vocab.txt
    siglip_name_or_path: str | None = (
        None  # SiglipVisionModel id or dir (vision_backbone=hf) [paper: "google/siglip-so400m-patch14-384"]
    )
    dino_name_or_path: str | None = (
        None  # DINOv2 or DINOv3 ViT-S/16 id or dir, via AutoModel; gated licence, never bundled in a checkpoint
        # [paper: "facebook/dinov3-vits16-pretrain-lvd1689m", the reference's; the paper's text says DINOv2]
    )
    vision_backbone: str | None = (
        None  # "hf" = SigLIP + DINO grids concatenated; "cnn" = small CNN (tiny, ours) [paper: "hf"]
    )
    freeze_vision_encoders: bool | None = None  # the paper freezes both encoders in both stages [paper: True]
    history_encoder_grad: bool | None = (
        None  # backprop into the encoder through the H-1 history frames too (ours; moot when frozen) [paper: True]
    )
    # Storage dtype of the FROZEN weights (the encoders; the LLM too in stage 1). Trained weights are always kept in
    # float32: they are AdamW's master weights (in bf16, an lr-2e-5 update of a 0.01 weight rounds to nothing).
    model_dtype: str | None = None  # [paper: "bfloat16"]
    # LeRobot's mixed-precision switch (lerobot-train turns it into Accelerate's mixed_precision): "bfloat16" or
    # "float16" runs forward and select_action under torch.autocast; "float32" runs everything in float32.
    dtype: str | None = None  # [paper: "bfloat16"]
    gradient_checkpointing: bool = False  # recompute the LLM's decoder layers in backward (HF gradient checkpointing)
    attn_implementation: str = "sdpa"  # transformers attention kernel for the LLM
    # "pretrained": the ids/dirs above give weights; "random": only their architecture (a local config.json or a
    # packaged copy, policy/base_configs.py), random weights, and the offline word-level tokenizer unless
    # tokenizer_name is set: for benchmarks of the real size where nothing can be downloaded.
    base_weights: str = "pretrained"

    # --- tiny models built from configs ---
    tiny_llm_hidden_size: int = 128  # tiny Qwen3 width D
    tiny_llm_layers: int = 4  # tiny Qwen3 decoder layers
    tiny_llm_heads: int = 4  # tiny Qwen3 attention heads
    tiny_llm_kv_heads: int = 2  # tiny Qwen3 key/value heads (GQA)
    tiny_llm_intermediate_size: int = 256  # tiny Qwen3 MLP width
    tiny_vit_hidden_size: int = 64  # tiny SigLIP width (vision_backbone=hf with empty ids)
    tiny_dino_hidden_size: int = 32  # tiny DINO width
    tiny_dino_family: str = "dinov2"  # the tiny DINO's class: "dinov2" or "dinov3" (ViT-S/16 with 4 registers)
    tiny_vit_layers: int = 2  # layers of both tiny ViTs
    tiny_vit_heads: int = 2  # heads of both tiny ViTs
    tiny_vit_patch_size: int = 16  # patch size of both tiny ViTs
    cnn_channels: tuple[int, ...] = (32, 64, 96, 128, 128)  # the 5 conv layers of the CNN encoder
    cnn_strides: tuple[int, ...] = (2, 2, 2, 1, 1)  # their strides: 128 px -> 16x16 map

    # --- frozen-feature cache (refertrack-cache-features) ---
    # The features/ folder written by refertrack-cache-features. Training on the cache dataset (its
    # observation.feature_row column) reads the pooled fine/coarse encoder tokens from there instead of decoding and
    # encoding frames. Needs frozen encoders and catalog_appearance="none". Empty = encode frames.
    feature_cache: str = ""

    # --- vision ---
    image_size: int | None = None  # frames are padded to a square and resized to this many pixels [paper: 384]
    fine_grid: int = 8  # current frame: fine_grid^2 = 64 tokens
    coarse_grid: int = 2  # history frames: coarse_grid^2 = 4 tokens each
    siglip_image_mean: tuple[float, float, float] = (0.5, 0.5, 0.5)  # SigLIP's own input normalization
    siglip_image_std: tuple[float, float, float] = (0.5, 0.5, 0.5)
    dino_image_mean: tuple[float, float, float] = (0.485, 0.456, 0.406)  # DINO's ImageNet normalization
    dino_image_std: tuple[float, float, float] = (0.229, 0.224, 0.225)
    cnn_image_mean: float = 0.5  # CNN input shift
    cnn_image_std: float = 0.25  # CNN input scale
    camera_view_angle_deg: float = 0.0  # yaw of the camera in the body frame, fed to the TVI view-angle MLP
    vision_fusion: str | None = (
        None  # "dino_siglip" = [DINO | SigLIP], SigLIP average-pooled to DINO's grid (reference, 24x24);
        # "siglip_dino" = [SigLIP | DINO], DINO bilinearly resized to SigLIP's grid (ours) [paper: "dino_siglip"]
    )
    frame_padding: str | None = None  # pad to a square: "center" (reference) or "corner" (ours) [paper: "center"]
    resize_mode: str | None = None  # square -> image_size: "bicubic" (reference) or "bilinear" (ours) [paper: bicubic]

    # --- the method ---
    history_len: int | None = (
        None  # frames in the window: history_len - 1 history frames + the current one [paper: 32, the paper's H=31]
    )
    num_slots: int | None = None  # K: catalog rows; slot K is <NO_EXIST> [paper: 20]
    num_waypoints: int = 8  # M: predicted waypoints (x, y, theta)
    dt: float = 0.1  # s between commands (10 fps data); waypoints integrate the commands at dt
    max_instruction_tokens: int | None = (
        None  # instructions are left-padded to this; longer ones raise ValueError [paper: 64]
    )
    waypoint_steps: tuple[int, ...] | None = (
        None  # pose index (commands integrated) of each waypoint; 0 = the origin; must hold 1 (the command sent)
        # [paper: (0, 1, 2, 3, 5, 6, 7, 8), the reference's]; unset in tiny = 1..M
    )
    waypoint_scale: tuple[float, float, float] | None = (
        None  # tanh output scale for x (m), y (m), theta (rad) [paper: (0.8, 0.8, 1.572); tiny: (2.0, 1.0, 1.6)]
    )
    use_refer_cot: bool = True  # emit the Refer-CoT slot token before <act> (ablation switch; off: the FIFO gets
    # observation.target.box when the batch has it (the paper's "oracle boxes" row), else zeros)
    use_tvbi: bool = True  # add P_bbox(referred box) to history indicators (ablation switch)
    # what select_action pushes into the FIFO of TVBI boxes: "referred" = the catalog row it referred to (the
    # method); "ground_truth" = the batch's observation.target.box (the paper's ablation "TVBI from ground-truth
    # boxes"; needs the env's expose_target_box). It still refers and acts as usual. Evaluation only.
    tvbi_boxes: str = "referred"
    fallback_stop: bool = True  # command zero velocity when the answer is <NO_EXIST>
    # select_action's command: the plan's mean velocity to the waypoint at this step, pose / (step * dt) (ours; a
    # waypoint step). 1 = the paper's step-1 waypoint / dt. Evaluation only: training and the checkpoint's weights
    # do not depend on it.
    command_horizon: int = 1
    # rad/s (ours; evaluation and deployment only): a <NO_EXIST> answer turns the robot at this rate towards the side
    # of the frame where it last referred to someone (a classical tracker's search): in place with fallback_stop,
    # else on the plan's forward speed; never referred yet: unchanged (with the stop: standing still). 0 = off.
    fallback_turn_rate: float = 0.0
    # m/s (ours; evaluation and deployment only): without fallback_stop, a <NO_EXIST> answer's forward and lateral
    # speeds are clipped to +- this, so that a plan that copies the base's own rising speed (the state input) cannot
    # run away while nobody is referred; with the target referred the command is untouched. 0 = off.
    fallback_max_speed: float = 0.0
    # 1/s (ours; evaluation and deployment only): IBVS's yaw law added to the command's yaw rate while a row is
    # referred, wz -= gain * the referred box centre's bearing (rad, from free_space_hfov_deg, the camera's field of
    # view): the referred person is kept nearer the image centre. 0 = off (the waypoints' yaw rate alone).
    refer_centre_gain: float = 0.0
    # how that yaw law meets the plan's: "add" (the plan's yaw rate plus it) or "replace" (it alone while a row is
    # referred, as IBVS; the plan's forward speed kept)
    refer_centre_mode: str = "add"
    # logit units (ours; evaluation and deployment only): added to the refer logit of the catalog row whose tracker
    # id (observation.catalog.track_id, ByteTrack's) is the one this policy last referred to, kept through
    # <NO_EXIST>: the referral sticks to a track unless the frame outweighs the bonus. 0 = the paper's argmax.
    refer_track_bonus: float = 0.0
    # cosine (ours; evaluation and deployment only, policy/appearance_gate.py): a referral whose RoI token has a
    # cosine similarity below this with the mean of the episode's first refer_gate_template_steps referred rows' RoI
    # tokens becomes <NO_EXIST> (needs catalog_appearance 'roi'). 0 = off (the paper's argmax).
    refer_gate_min_cos: float = 0.0
    refer_gate_template_steps: int = 5
    # and with this, a referral to the tracker id referred to last (observation.catalog.track_id) passes the gate
    # whatever its cosine: only a change of track is checked
    refer_gate_keep_track: bool = False
    # logits per unit of cosine (ours; evaluation and deployment only, policy/appearance_gate.py): once the appearance
    # template of the episode's first refer_gate_template_steps referrals is complete, each valid catalog row's refer
    # logit gains refer_reid_weight * (its RoI token's cosine to the template - refer_reid_center), so a target back in
    # the catalog can win the referral back from a distractor (re-identification; the gate above only declines).
    # Needs catalog_appearance 'roi'. 0 = off (the paper's argmax).
    refer_reid_weight: float = 0.0
    refer_reid_center: float = 0.7
    # logits (ours; evaluation and deployment only, policy/motion_prior.py): while a constant-velocity model of the
    # referred box predicts where it is (up to refer_motion_max_gap steps after the last referral), each valid catalog
    # row's refer logit gains refer_motion_weight * (score - refer_motion_center), score = exp(-d^2 / (2 sigma^2)) of
    # its distance d (centre and height, in box heights) to the prediction, so a referral follows the referred
    # person's motion through a crossing and a row far from it loses to <NO_EXIST>. sigma = refer_motion_sigma +
    # refer_motion_sigma_growth per step without a referral; the velocity is smoothed by refer_motion_smoothing per
    # referral. 0 = off (the paper's argmax).
    refer_motion_weight: float = 0.0
    refer_motion_center: float = 0.0
    refer_motion_sigma: float = 0.5
    refer_motion_sigma_growth: float = 0.0
    refer_motion_smoothing: float = 0.5
    refer_motion_max_gap: int = 10
    # steps (ours; evaluation and deployment only): while the tracker id referred to last has been out of the catalog
    # for at most this many steps, a referral to another id becomes <NO_EXIST>: the person may be behind someone
    # crossing and come back under its id (ByteTrack keeps lost tracks). Needs observation.catalog.track_id. 0 = off.
    refer_switch_delay_steps: int = 0
    # logits added to <NO_EXIST>'s refer logit before the argmax (ours; evaluation and deployment only): < 0 refuses
    # less, so a close second row is referred instead. 0 = off.
    refer_none_bias: float = 0.0
    # a <NO_EXIST> answer kept on the person referred to last (ours; evaluation and deployment only): "track" = the
    # row holding the last referred tracker id (needs observation.catalog.track_id); "motion" = the row the motion
    # prior (refer_motion_*) scores highest, when that score is at least refer_hold_min_score. "off" = the answer.
    refer_hold: str = "off"
    refer_hold_min_score: float = 0.5
    # what select_action refers to (ours; evaluation only, a diagnostic): "model" = the argmax of the refer logits
    # (the method); "ground_truth" = the catalog row that equals the batch's observation.target.box, <NO_EXIST> when
    # it is zeros (needs the env's expose_target_box): the waypoints of a policy that always refers right.
    refer_from: str = "model"
    # which of the model's wrong referrals refer_from='ground_truth' replaces by the true row ("+"-joined kinds of
    # REFER_ERRORS; the model's own referral, after the checks above, stays otherwise): all three = always the true
    # row; e.g. "declined" alone measures what the model's refusals of a visible target cost.
    refer_fix: str = "declined+other_shown+other_hidden"
    # what refer_hold and refer_from='ground_truth' move (ours; evaluation and deployment only): "referral" = the
    # referral itself (the reported slot, the TVBI queue and the waypoints' answer token); "plan" = only the answer
    # token the waypoints are planned on: the reported referral and the TVBI queue keep the model's own answer, so a
    # held or corrected row steers the base without entering the box history that later referrals read.
    refer_override_scope: str = "referral"
    # stall recovery (ours; evaluation and deployment only, lerobot_refertrack/stall.py): after stall_detect_steps
    # steps of a forward command (> stall_command_min m/s) with no measured forward motion (< stall_speed_max m/s, from
    # observation.state), the next stall_backout_steps commands back out at stall_backout_speed m/s, the policy's yaw
    # rate kept. The defaults are the oracle's unstick rule. 0 = off (the paper's policy alone).
    stall_backout_steps: int = 0
    stall_detect_steps: int = 3
    stall_command_min: float = 0.2
    stall_speed_max: float = 0.05
    stall_backout_speed: float = 0.5
    # free-space steering (ours; evaluation and deployment only, lerobot_refertrack/avoid.py): a forward command whose
    # next steer_horizon_s of drive runs into what a free-space scan shows turns onto the nearest free column's bearing
    # (a local planner's obstacle check). "off" = the paper's policy alone; "predicted" = the free-space head's scan
    # (needs aux_free_space_loss_weight > 0); "floor" = where the floor's colour ends in each image column, projected
    # on the floor plane (perception/floor.py, no weights: the camera's pose and fields of view below); "ground_truth"
    # = the env's observation.free_space (a diagnostic: the steering's ceiling; evt_track gives it with
    # --env.expose_free_space=true).
    steer_free_space: str = "off"
    steer_horizon_s: float = 1.0
    steer_clearance_m: float = 0.35  # the sim robot's 0.25 m radius plus 0.1 m
    steer_min_check_m: float = 0.5
    steer_blocked_turn_rate: float = 1.0
    steer_hold_turn: bool = False  # a turn in place, once begun, keeps its side until a forward command is sent
    # the "floor" scan's camera (the sim's: level, 1.2 m up, 90 deg square) and its floor-colour tolerance
    floor_camera_height_m: float = 1.2
    floor_camera_pitch_deg: float = 0.0  # downwards positive
    floor_vfov_deg: float = 90.0  # the horizontal one is free_space_hfov_deg
    floor_color_tol: float = 0.08  # largest RGB channel difference (in [0, 1]) of a floor pixel to the floor colour
    floor_box_margin: float = 0.0  # people's catalog boxes, left out of the scan, widened by this share on each side
    wrong_target_rate: float = 0.1  # training: chance a history box is replaced by another person's box or zeros
    history_dropout: float | None = (
        None  # training: chance a nav sample's whole TVBI history is "not seen" (zeros), the label kept: the refer
        # must then come from the instruction and the frame, as after a <NO_EXIST> in closed loop [paper: 0.0]
    )
    wrong_target_zero_frac: float = 0.5  # of the injected errors, the fraction that become zeros (<NO_EXIST>)
    wrong_target_max_iou: float = 0.5  # a "wrong" box must overlap the target's box less than this IoU
    # Refer crops (ours; training, 0 = off): the share of navigation rows seen through a zoom window of side
    # refer_crop_scale (fractions of the frame) aimed at a random person of the current catalog, every frame of the
    # window and its boxes mapped into it (policy/augment.py), so the target need not be central; a box with less
    # than refer_crop_min_visible of its width or height inside becomes padding. Those rows train the referral only
    # (their waypoints were the expert's for the uncropped camera).
    refer_crop_prob: float = 0.0
    refer_crop_scale: tuple[float, float] = (0.6, 0.9)
    refer_crop_min_visible: float = 0.5
    # Wrong-track histories (ours; training, 0 = off): the share of navigation rows whose instruction describes the
    # target (not "the first person you see") that get one distractor's boxes, followed by its tracker id, as their
    # whole TVBI history, the label kept on the target (policy/wrong_track.py): the identity switch of closed loop,
    # with the description to overrule it. Needs observation.catalog.track_id and task in the batch.
    wrong_track_prob: float = 0.0
    # Closed-loop histories (ours; training, 0 = off): the share of navigation rows whose TVBI history is the
    # driver's recorded queue (schema.TVBI_BOX_KEY: the boxes a refertrack-dagger checkpoint referred, with its
    # refusals and its wrong referrals) instead of the target's labelled boxes, the label kept on the target. Rows
    # the expert drove record the target's box there, so for them nothing changes.
    driver_history_prob: float = 0.0

    # --- reference arithmetic vs our earlier choices (reference in paper, ours in tiny) ---
    token_vocabulary: str | None = (
        None  # "reference" = 1-based <obj_k> + 6 markers, the act token a parameter, the embedding resized to the
        # tokenizer (27 added rows, 151696 for Qwen3); "ours" = <ped_k> 0-based + <act>, grown only [paper: reference]
    )
    indicator_mlp_norm: bool | None = None  # LayerNorm after the first Linear of the TVI and box MLPs [paper: True]
    catalog_null_box: bool | None = (
        None  # <NO_EXIST> carries the zero-box token P_bbox(0); invalid slots hold a learned null box [paper: True]
    )
    position_ids: str | None = (
        None  # "sequential" = RoPE positions 0..L-1 over masked slots too (reference); "from_mask" = cumsum of
        # the mask, padding-invariant (ours). Left instruction padding is skipped by both [paper: "sequential"]
    )
    time_index: str | None = (
        None  # TVI time input: "raw" frame number in the window 0..H-1 (reference); "normalized" to [0, 1] (ours)
    )
    history_box_padding: str | None = (
        None  # history frames before the episode start: "earliest" = the earliest real seen box (reference);
        # "zero" = not seen (ours) [paper: "earliest"]
    )

    # --- ours, beyond the paper (off here; on in the tiny preset) ---
    catalog_appearance: str | None = (
        None  # "none" = geometry-only slots (paper); "roi" = + RoI-pooled own features [paper: "none"]
    )
    refer_readout: str | None = (
        None  # "token" = LM-head logits over the K+1 slot tokens (paper); "pointer" = q.k scores [paper: "token"]
    )
    pointer_dim: int = 128  # query/key width of the pointer readout
    # Pixel crops of the catalog (ours, off = (0, 0)): each box cut from the current frame's pixels at (h, w) by
    # torchvision's roi_align, read by a small CNN, added to the box's RoI token (needs catalog_appearance="roi").
    # The RoI token alone averages the 8 px cells of a 16x16 grid inside a box, so a red top over blue trousers and a
    # blue top over red trousers pool to close features; the crop keeps the layout and the pixels.
    roi_crop_hw: tuple[int, int] = (0, 0)
    roi_crop_channels: tuple[int, ...] = (32, 64)  # the crop CNN's 3x3 convs (the last one strided by 2)
    # The track cue (ours, off): each catalog row's IoU, centre offset and height ratio with the latest seen TVBI
    # history box, and that box's age, through a zero-initialised MLP added to the row's box token
    # (policy/track_cue.py): the comparison a tracker's association makes, handed to the model per row.
    track_cue: bool = False
    aux_attribute_loss_weight: float | None = (
        None  # weight of the target-RoI attribute CE (needs catalog_appearance=roi) [paper: 0.0]
    )

    state_input: bool | None = (
        None  # add P_state(observation.state, the measured body velocity) to the act token [paper: False]
    )
    answer_box: bool | None = (
        None  # the referred row's box reaches the answer token (P_bbox + RoI) and the planner (an MLP) [paper: False]
    )
    # the measured-velocity components that state_input reads (schema.STATE_NAMES); the others reach P_state as 0.
    # Without "x.vel" the forward speed must come from the frames and boxes: a policy that reads its own forward
    # speed learns to keep it (the labels' strongest predictor offline), and then cannot brake (README, issue 9).
    state_input_axes: tuple[str, ...] = schema.STATE_NAMES
    # past-motion dropout (ours, training only; Bansal et al. 2018, ChauffeurNet): the chance a sample's measured
    # velocity reaches P_state as zeros, the label kept, so the waypoints cannot come from copying it alone
    state_dropout: float = 0.0

    # --- loss ---
    waypoint_loss_weight: float = 10.0  # alpha in alpha*MSE(waypoints) + CE(refer) + CE(text)
    refer_loss_weight: float = 1.0  # weight of CE(refer token)
    # (ours, training; 0 = off) the refer CE of rows labelled <NO_EXIST> while the current catalog holds someone (the
    # target hidden, others in view) is weighted 1 + this: the closed-loop identity switches of DT and AT are
    # confident referrals to a distractor while the target is out of the catalog
    refer_absent_weight: float = 0.0
    # (ours, training; 0 = off) the refer CE of rows labelled with a catalog row that the model itself answers with
    # <NO_EXIST> (its argmax, detached) is weighted 1 + this: in closed loop the tiny policy refuses a visible target
    # among look-alikes on about 4% of AT steps, and correcting those refusals alone is worth 25 SR points (README "AG")
    refer_declined_weight: float = 0.0
    text_loss_weight: float = 1.0  # weight of CE(text), Refer-QA samples only
    # "sum_axes": squared errors summed over (x, y, theta), averaged over valid waypoints: the paper's and the
    # reference code's L_nav. "mean": also averaged over the 3 axes (a third of it; this repo's loss before issue 11).
    waypoint_loss_reduction: str = "sum_axes"
    # (ours, training) weights of the squared waypoint errors per axis (x, y, theta): the tiny policy turns with a
    # fifth of the expert's yaw gain on the target's bearing (README "AA"); a theta weight > 1 asks the loss for the
    # heading. (1, 1, 1) = the paper's L_nav.
    waypoint_axis_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    # (ours, training) weights of the squared waypoint errors per waypoint (one per waypoint_steps entry), used as
    # given. The command sent is the first waypoint, whose pose error is about 1/64 of the eighth's at the same
    # velocity error, so the paper's loss spends little on it. None = all 1 (the paper's L_nav).
    waypoint_step_weights: tuple[float, ...] | None = None
    # (ours) several plans per step (multiple-hypothesis prediction): the planner decodes planner_modes plans and a
    # score for each; training fits the label's nearest plan (relaxed winner-take-all, the others weighted
    # planner_mode_eps in all) and the scores to which plan that was (CE, weight planner_mode_loss_weight); the
    # command comes from the best-scored plan. The expert switches between pursuing, routing by its map, backing up
    # and unsticking, and one MSE plan fits their mean (README "AC"). Plan 0 is the single plan's head, so a
    # checkpoint with one plan loads and its plan starts as plan 0. 1 = the paper's single plan.
    planner_modes: int = 1
    planner_mode_eps: float = 0.05
    planner_mode_loss_weight: float = 1.0
    # (ours, evaluation) the plan sent with several plans: -1 the best-scored (as trained), k always plan k (a probe of
    # what each plan does in closed loop, README "AC")
    planner_send: int = -1
    # keyframe focus against copying (ours; Wen et al. 2021, "Keyframe-Focused Visual Imitation Learning"): a nav
    # sample's waypoint error is weighted by 1 + keyframe_weight * e, e = the RMS pose distance (m, rad) between its
    # label waypoints and those of holding the measured velocity (observation.state), weights renormalised to mean 1
    # over the batch's nav samples. The frames where the expert changes speed (braking, turning, starting) weigh more
    # than the cruise frames that copying the last velocity already fits. 0 = off (the paper's plain MSE).
    keyframe_weight: float = 0.0
    # free space per image column (ours; Mirowski et al. 2017's auxiliary depth): a head on the current frame's
    # feature map predicts schema.FREE_SPACE_KEY (metres of free floor along each column's bearing, sim/free_space.py),
    # smooth-L1 on the range's fraction, nav rows only. 0 = off (no head). With free_space_to_planner the prediction
    # (detached) is also added to the planner's input through an MLP.
    aux_free_space_loss_weight: float = 0.0
    free_space_to_planner: bool = False
    free_space_columns: int = schema.FREE_SPACE_COLUMNS  # the label's width (the dataset's)
    free_space_range_m: float = schema.FREE_SPACE_RANGE_M  # the label's ceiling: the head's output scale
    free_space_rows: int = 8  # feature-map rows the head reads per column (average-pooled to this many)
    free_space_hidden: int = 16  # channels of its 1x1 conv
    free_space_hfov_deg: float = 90.0  # the label's camera field of view (the sim's): the columns' bearings

    # --- new token embeddings (only when the LLM comes from a pretrained base; a checkpoint has them trained) ---
    # "mean": rows of the added tokens (<ped_k>, <NO_EXIST>, ...) = the mean of the base vocabulary's rows plus
    # Gaussian noise with new_token_init_cov_scale x the rows' per-dimension variance (transformers' mean_resizing
    # draws from N(mean, 1e-5 * covariance); we keep its diagonal), as the reference code does. "keep": Qwen's rows.
    new_token_init: str = "mean"
    new_token_init_cov_scale: float = 1e-5

    # --- training ---
    stage: int = 2  # 1 = projector only; 2 = everything but the frozen encoders
    lr_llm: float | None = None  # LLM learning rate [paper: 2e-5]
    lr_new: float | None = None  # projectors, P_bbox, TVI and other new modules [paper: 1e-4]
    lr_head: float | None = None  # planner head (the paper's code; the paper says 1e-4) [paper: 2e-4]
    weight_decay: float = 0.0  # AdamW weight decay
    grad_clip_norm: float = 1.0  # gradient norm clip
    # torch's fused AdamW: one kernel per step; the default foreach AdamW allocates a temporary the size of all
    # trained weights (16 GB at 4B float32), which does not fit beside 62 GB of weights, grads and moments on 80 GB
    optimizer_fused: bool = True
    scheduler_warmup_steps: int | None = None  # linear warm-up steps [paper: 500]
    scheduler_decay_steps: int | None = None  # cosine decay steps (the paper's 20K stage-2 steps) [paper: 20000]
    scheduler_decay_lr_ratio: float = 0.1  # final lr as a fraction of each group's peak

    # --- deployment (ours) ---
    detector: str = "none"  # catalog from pixels if absent: "none" (must arrive), "hog", "yolo_evt", "yolo[:<w>[@px]]"

    # --- inference (bench switches) ---
    use_kv_cache: bool = True  # pass 2 feeds only the 3 new tokens on pass 1's cache; False = full recompute
    recompute_history: bool = False  # True = re-encode all H frames each step (the naive baseline)

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,  # the encoders normalize themselves
            "STATE": NormalizationMode.IDENTITY,  # the policy ignores the state; catalog/labels are never normalized
            "ACTION": NormalizationMode.IDENTITY,  # the planner tanh-scales per axis; velocities are integrated
        }
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        self._choice("preset", PRESETS)
        preset = TINY_OVERRIDES if self.preset == "tiny" else PAPER_DEFAULTS
        if self.aux_attribute_loss_weight is None and self.catalog_appearance not in (None, "roi"):
            self.aux_attribute_loss_weight = 0.0  # the aux loss reads the RoI: off when RoI is switched off
        for name in PAPER_DEFAULTS:  # a field left unset (None) takes the preset's value
            if getattr(self, name) is None:
                setattr(self, name, preset[name])
        if not self.tokenizer_source and self.tiny_vocab is None:
            self.tiny_vocab = default_tiny_vocab()
        self._choice("vision_backbone", VISION_BACKBONES)
        self._choice("catalog_appearance", CATALOG_APPEARANCES)
        self._choice("refer_readout", REFER_READOUTS)
        self._choice("stage", STAGES)
        self._choice("model_dtype", DTYPES)
        self._choice("dtype", DTYPES)
        self._choice("base_weights", BASE_WEIGHTS)
        self._choice("waypoint_loss_reduction", WAYPOINT_LOSS_REDUCTIONS)
        self._choice("new_token_init", NEW_TOKEN_INITS)
        if self.feature_cache:
            if not self.freeze_vision_encoders:
                raise ValueError(
                    f"feature_cache={self.feature_cache!r} needs frozen encoders (freeze_vision_encoders=true): "
                    "cached features of a trained encoder go stale"
                )
            if self.catalog_appearance != "none":
                raise ValueError(
                    f"feature_cache needs catalog_appearance='none' (RoI pooling reads the full feature grid, the "
                    f"cache holds the pooled tokens), got {self.catalog_appearance!r}"
                )
        for name, allowed in (
            ("token_vocabulary", TOKEN_VOCABULARIES),
            ("position_ids", POSITION_IDS),
            ("time_index", TIME_INDICES),
            ("vision_fusion", VISION_FUSIONS),
            ("frame_padding", FRAME_PADDINGS),
            ("resize_mode", RESIZE_MODES),
            ("history_box_padding", HISTORY_BOX_PADDINGS),
            ("tiny_dino_family", DINO_FAMILIES),
        ):
            self._choice(name, allowed)
        axes = self.state_input_axes
        if axes and all(isinstance(a, str) and len(a) == 1 for a in axes):
            axes = "".join(axes)  # draccus decodes a CLI override of a loaded config, "[y.vel,omega.vel]", by letter
        if isinstance(axes, str):
            axes = [a.strip(" '\"") for a in axes.strip(" []()").split(",")]
        self.state_input_axes = schema.check_state_names(axes, "state_input_axes")
        self.set_tvbi_boxes(self.tvbi_boxes)
        self._check_free_space()  # before the evaluation fields: the steering reads free_space_range_m
        self._check_waypoint_steps()
        check_detector_spec(self.detector, "detector")
        for name in ("history_len", "num_slots", "num_waypoints", "max_instruction_tokens", "fine_grid", "image_size"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.coarse_grid < 1 or self.coarse_grid > self.fine_grid:
            raise ValueError(f"coarse_grid must be in [1, fine_grid={self.fine_grid}], got {self.coarse_grid}")
        if self.dt <= 0:
            raise ValueError(f"dt must be > 0 seconds, got {self.dt}")
        for name in (
            "wrong_target_rate",
            "wrong_target_zero_frac",
            "history_dropout",
            "refer_crop_prob",
            "wrong_track_prob",
            "driver_history_prob",
            "state_dropout",
        ):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        self._check_refer_crop()
        if self.track_cue and not self.use_tvbi:
            raise ValueError("track_cue=True needs use_tvbi=True: the cue compares the catalog with the TVBI boxes")
        for name in ("wrong_track_prob", "driver_history_prob"):
            if getattr(self, name) > 0 and not self.use_tvbi:
                raise ValueError(f"{name}={getattr(self, name)} needs use_tvbi=True (it rewrites TVBI boxes)")
        if len(self.waypoint_scale) != 3 or min(self.waypoint_scale) <= 0:
            raise ValueError(f"waypoint_scale must be 3 positive numbers (x, y, theta), got {self.waypoint_scale}")
        if len(self.cnn_channels) != len(self.cnn_strides):
            raise ValueError(
                f"cnn_channels and cnn_strides must have the same length, got {self.cnn_channels} / {self.cnn_strides}"
            )
        weights = _positive_weights(self.waypoint_axis_weights, 3)
        if weights is None:
            raise ValueError(
                f"waypoint_axis_weights must be 3 finite numbers > 0 (x, y, theta), got {self.waypoint_axis_weights}"
            )
        self.waypoint_axis_weights = weights
        if self.keyframe_weight < 0:
            raise ValueError(f"keyframe_weight must be >= 0 (0 = off), got {self.keyframe_weight}")
        if not _int_at_least(self.planner_modes, 1):
            raise ValueError(f"planner_modes must be an integer >= 1 (1 = one plan), got {self.planner_modes!r}")
        if not 0.0 <= self.planner_mode_eps < 1.0:
            raise ValueError(f"planner_mode_eps must be in [0, 1), got {self.planner_mode_eps}")
        if not self.planner_mode_loss_weight >= 0:
            raise ValueError(f"planner_mode_loss_weight must be >= 0, got {self.planner_mode_loss_weight}")
        if not self.refer_absent_weight >= 0:  # NaN too
            raise ValueError(f"refer_absent_weight must be >= 0 (0 = off), got {self.refer_absent_weight}")
        if not self.refer_declined_weight >= 0:  # NaN too
            raise ValueError(f"refer_declined_weight must be >= 0 (0 = off), got {self.refer_declined_weight}")
        if self.aux_attribute_loss_weight < 0:
            raise ValueError(f"aux_attribute_loss_weight must be >= 0, got {self.aux_attribute_loss_weight}")
        if self.aux_attribute_loss_weight > 0 and self.catalog_appearance != "roi":
            raise ValueError(
                "aux_attribute_loss_weight > 0 needs catalog_appearance='roi' (the loss reads the target's RoI), "
                f"got catalog_appearance={self.catalog_appearance!r}"
            )
        crop = tuple(int(v) for v in self.roi_crop_hw)
        if len(crop) != 2 or (crop != (0, 0) and min(crop) < 2):
            raise ValueError(f"roi_crop_hw must be (h, w) >= 2 pixels each, or (0, 0) = off, got {self.roi_crop_hw}")
        self.roi_crop_hw = crop
        if crop != (0, 0) and self.catalog_appearance != "roi":
            raise ValueError(
                f"roi_crop_hw={crop} needs catalog_appearance='roi' (the crop feature is added to the box's RoI "
                f"token), got catalog_appearance={self.catalog_appearance!r}"
            )
        if not self.roi_crop_channels or min(self.roi_crop_channels) < 1:
            raise ValueError(f"roi_crop_channels must be >= 1 channels per conv, got {self.roi_crop_channels}")
        if self.vision_backbone == "cnn" and self.freeze_vision_encoders:
            raise ValueError("vision_backbone='cnn' has no pretrained weights: set freeze_vision_encoders=false")

    def _check_refer_crop(self) -> None:
        scale = tuple(float(v) for v in self.refer_crop_scale)
        if len(scale) != 2 or not 0.0 < scale[0] <= scale[1] <= 1.0:
            raise ValueError(
                f"refer_crop_scale must be (min, max) window sides with 0 < min <= max <= 1 (fractions of the "
                f"frame), got {self.refer_crop_scale}"
            )
        self.refer_crop_scale = scale
        if not 0.0 < self.refer_crop_min_visible <= 1.0:
            raise ValueError(f"refer_crop_min_visible must be in (0, 1], got {self.refer_crop_min_visible}")
        if self.refer_crop_prob > 0 and self.feature_cache:
            raise ValueError(
                f"refer_crop_prob={self.refer_crop_prob} crops the frames, and feature_cache={self.feature_cache!r} "
                "holds no frames, only pooled features: set refer_crop_prob=0"
            )

    def set_tvbi_boxes(self, value: str) -> None:
        """Sets ``tvbi_boxes``, validated: also the override of a loaded checkpoint (``refertrack-eval --tvbi-boxes``,
        ``refertrack-bench eval`` ``path@gtbox``), which needs no retraining since only ``select_action`` reads it."""
        if value not in TVBI_BOXES:
            raise ValueError(f"tvbi_boxes must be one of {list(TVBI_BOXES)}, got {value!r}")
        if value == "ground_truth" and not self.use_tvbi:
            raise ValueError(
                "tvbi_boxes='ground_truth' needs use_tvbi=True: without TVBI the history boxes are never read"
            )
        self.tvbi_boxes = value

    def _check_free_space(self) -> None:
        if self.aux_free_space_loss_weight < 0:
            raise ValueError(
                f"aux_free_space_loss_weight must be >= 0 (0 = off), got {self.aux_free_space_loss_weight}"
            )
        if self.free_space_to_planner and self.aux_free_space_loss_weight == 0:
            raise ValueError("free_space_to_planner=true needs aux_free_space_loss_weight > 0 (the head it reads)")
        for name in ("free_space_columns", "free_space_rows", "free_space_hidden"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.free_space_range_m <= 0:
            raise ValueError(f"free_space_range_m must be > 0 metres, got {self.free_space_range_m}")
        if not 0 < self.free_space_hfov_deg < 180:
            raise ValueError(f"free_space_hfov_deg must be in (0, 180) degrees, got {self.free_space_hfov_deg}")

    def _check_waypoint_steps(self) -> None:
        if self.waypoint_steps is None:  # tiny: waypoint j is the pose after j + 1 commands
            self.waypoint_steps = tuple(range(1, self.num_waypoints + 1))
        steps = tuple(int(s) for s in self.waypoint_steps)
        if len(steps) != self.num_waypoints:
            raise ValueError(f"waypoint_steps must have num_waypoints={self.num_waypoints} entries, got {list(steps)}")
        if steps[0] < 0 or any(b <= a for a, b in zip(steps, steps[1:])) or 1 not in steps:
            raise ValueError(f"waypoint_steps must be increasing, >= 0 and contain 1 (the command sent), got {steps}")
        self.waypoint_steps = steps
        if self.waypoint_step_weights is not None:
            weights = _positive_weights(self.waypoint_step_weights, len(steps))
            if weights is None:
                raise ValueError(
                    f"waypoint_step_weights must be {len(steps)} finite numbers > 0 (one per waypoint step "
                    f"{list(steps)}) or None, got {self.waypoint_step_weights}"
                )
            self.waypoint_step_weights = weights
        self.check_evaluation_fields()

    def check_evaluation_fields(self) -> None:
        """The fields an evaluation may set on a loaded config (``refertrack-bench eval``'s ``@name=value``): checked
        here at construction and again after such an override."""
        if self.command_horizon not in self.waypoint_steps or self.command_horizon < 1:
            raise ValueError(
                f"command_horizon must be one of the waypoint steps >= 1 {[s for s in self.waypoint_steps if s >= 1]}, "
                f"got {self.command_horizon}"
            )
        if not _int_at_least(self.planner_send, -1):
            raise ValueError(
                f"planner_send must be -1 (the best-scored plan) or a plan index >= 0, got {self.planner_send!r}"
            )
        if self.planner_send >= self.planner_modes:
            raise ValueError(f"planner_send={self.planner_send} needs planner_modes > it, got {self.planner_modes}")
        if not self.refer_track_bonus >= 0:  # NaN too
            raise ValueError(f"refer_track_bonus must be >= 0 logits (0 = off), got {self.refer_track_bonus}")
        if not self.refer_centre_gain >= 0:  # NaN too
            raise ValueError(f"refer_centre_gain must be >= 0 (1/s, 0 = off), got {self.refer_centre_gain}")
        if self.refer_centre_mode not in REFER_CENTRE_MODES:
            raise ValueError(
                f"refer_centre_mode must be one of {list(REFER_CENTRE_MODES)}, got {self.refer_centre_mode!r}"
            )
        if self.fallback_turn_rate < 0:
            raise ValueError(f"fallback_turn_rate must be >= 0 rad/s (0 = stand still), got {self.fallback_turn_rate}")
        if not (self.fallback_max_speed >= 0 and math.isfinite(self.fallback_max_speed)):  # NaN too
            raise ValueError(f"fallback_max_speed must be finite m/s >= 0 (0 = off), got {self.fallback_max_speed}")
        if self.refer_gate_min_cos != 0:
            if not 0 < self.refer_gate_min_cos < 1:  # NaN too
                raise ValueError(f"refer_gate_min_cos must be in (0, 1) (0 = off), got {self.refer_gate_min_cos}")
            if self.catalog_appearance != "roi" or not self.use_refer_cot:
                raise ValueError(
                    "refer_gate_min_cos > 0 reads the referred rows' RoI tokens: it needs catalog_appearance='roi' "
                    f"and use_refer_cot=True, got {self.catalog_appearance!r} and {self.use_refer_cot}"
                )
        if not (self.refer_reid_weight >= 0 and math.isfinite(self.refer_reid_weight)):  # NaN too
            raise ValueError(f"refer_reid_weight must be finite logits >= 0 (0 = off), got {self.refer_reid_weight}")
        if not -1 <= self.refer_reid_center <= 1:  # NaN too
            raise ValueError(f"refer_reid_center must be a cosine in [-1, 1], got {self.refer_reid_center}")
        if self.refer_reid_weight > 0 and (self.catalog_appearance != "roi" or not self.use_refer_cot):
            raise ValueError(
                "refer_reid_weight > 0 reads the catalog rows' RoI tokens: it needs catalog_appearance='roi' and "
                f"use_refer_cot=True, got {self.catalog_appearance!r} and {self.use_refer_cot}"
            )
        if not (self.refer_motion_weight >= 0 and math.isfinite(self.refer_motion_weight)):  # NaN too
            raise ValueError(
                f"refer_motion_weight must be finite logits >= 0 (0 = off), got {self.refer_motion_weight}"
            )
        if not 0 <= self.refer_motion_center <= 1:  # NaN too
            raise ValueError(f"refer_motion_center must be a score in [0, 1], got {self.refer_motion_center}")
        if self.refer_motion_weight > 0 and not self.use_refer_cot:
            raise ValueError("refer_motion_weight > 0 moves the referral: it needs use_refer_cot=True")
        if self.refer_gate_keep_track and self.refer_gate_min_cos == 0:
            raise ValueError("refer_gate_keep_track=True changes the appearance gate: it needs refer_gate_min_cos > 0")
        if self.refer_switch_delay_steps < 0:
            raise ValueError(f"refer_switch_delay_steps must be >= 0 (0 = off), got {self.refer_switch_delay_steps}")
        if not math.isfinite(self.refer_none_bias):
            raise ValueError(f"refer_none_bias must be a finite logit offset (0 = off), got {self.refer_none_bias}")
        if self.refer_none_bias != 0 and not self.use_refer_cot:
            raise ValueError("refer_none_bias moves the referral: it needs use_refer_cot=True")
        if self.refer_hold not in REFER_HOLDS:
            raise ValueError(f"refer_hold must be one of {list(REFER_HOLDS)}, got {self.refer_hold!r}")
        if self.refer_hold != "off" and not self.use_refer_cot:
            raise ValueError(f"refer_hold={self.refer_hold!r} moves the referral: it needs use_refer_cot=True")
        if not 0 < self.refer_hold_min_score <= 1:  # NaN too
            raise ValueError(f"refer_hold_min_score must be a motion score in (0, 1], got {self.refer_hold_min_score}")
        if self.refer_gate_template_steps < 1:
            raise ValueError(f"refer_gate_template_steps must be >= 1, got {self.refer_gate_template_steps}")
        if self.refer_from not in REFER_FROM:
            raise ValueError(f"refer_from must be one of {list(REFER_FROM)}, got {self.refer_from!r}")
        if self.refer_from == "ground_truth" and not self.use_refer_cot:
            raise ValueError("refer_from='ground_truth' needs use_refer_cot=True: nothing is referred without it")
        if self.refer_fix_kinds() != set(REFER_ERRORS) and self.refer_from != "ground_truth":
            raise ValueError(f"refer_fix={self.refer_fix!r} corrects referrals: it needs refer_from='ground_truth'")
        if self.refer_override_scope not in OVERRIDE_SCOPES:
            raise ValueError(
                f"refer_override_scope must be one of {list(OVERRIDE_SCOPES)}, got {self.refer_override_scope!r}"
            )
        if self.refer_override_scope != "referral" and self.refer_hold == "off" and self.refer_from == "model":
            raise ValueError(
                f"refer_override_scope={self.refer_override_scope!r} scopes refer_hold or refer_from='ground_truth': "
                "it needs one of them on"
            )
        self.stall_recovery()  # raises on a bad stall_* value
        self.steering()  # raises on a bad steer_* value
        self.floor_scan()  # raises on a bad floor_* value
        self.motion_prior(1)  # raises on a bad refer_motion_* value

    def refer_fix_kinds(self) -> frozenset[str]:
        """The kinds of wrong referral refer_from='ground_truth' corrects, from refer_fix."""
        kinds = frozenset(self.refer_fix.split("+"))
        if not kinds <= set(REFER_ERRORS):  # an empty kind ("a++b") too
            raise ValueError(f"refer_fix must be '+'-joined kinds of {list(REFER_ERRORS)}, got {self.refer_fix!r}")
        return kinds

    def stall_recovery(self) -> StallRecoveryConfig | None:
        """The stall recovery select_action applies, from the stall_* fields; None when stall_backout_steps is 0."""
        try:
            rec = StallRecoveryConfig(
                detect_steps=self.stall_detect_steps,
                backout_steps=self.stall_backout_steps,
                command_min=self.stall_command_min,
                speed_max=self.stall_speed_max,
                backout_speed=self.stall_backout_speed,
            )
        except ValueError as err:
            raise ValueError(f"the stall_* fields (stall_<name> below): {err}") from err
        return rec if rec.backout_steps > 0 else None

    def steering(self) -> SteerConfig | None:
        """The free-space steering select_action applies, from the steer_* fields; None when steer_free_space is off."""
        if self.steer_free_space not in STEER_FREE_SPACE:
            raise ValueError(f"steer_free_space must be one of {list(STEER_FREE_SPACE)}, got {self.steer_free_space!r}")
        if self.steer_free_space == "predicted" and self.aux_free_space_loss_weight == 0:
            raise ValueError("steer_free_space='predicted' needs aux_free_space_loss_weight > 0 (the head it reads)")
        try:
            steer = SteerConfig(
                horizon_s=self.steer_horizon_s,
                clearance_m=self.steer_clearance_m,
                min_check_m=self.steer_min_check_m,
                blocked_turn_rate=self.steer_blocked_turn_rate,
                range_m=self.free_space_range_m,
                hold_turn=self.steer_hold_turn,
            )
        except ValueError as err:
            raise ValueError(f"the steer_* fields (steer_<name> below): {err}") from err
        return None if self.steer_free_space == "off" else steer

    def motion_prior(self, batch_size: int) -> MotionPrior:
        """A fresh referred-box motion model for ``batch_size`` envs, from the refer_motion_* fields."""
        try:
            return MotionPrior(
                self.refer_motion_sigma,
                self.refer_motion_smoothing,
                self.refer_motion_max_gap,
                batch_size,
                sigma_growth=self.refer_motion_sigma_growth,
            )
        except ValueError as err:
            raise ValueError(f"the refer_motion_* fields (refer_motion_sigma, ...): {err}") from err

    def floor_scan(self) -> FloorScanConfig:
        """The "floor" scan's settings, from the floor_* and free_space_* fields."""
        try:
            return FloorScanConfig(
                columns=self.free_space_columns,
                max_range_m=self.free_space_range_m,
                hfov_deg=self.free_space_hfov_deg,
                vfov_deg=self.floor_vfov_deg,
                camera_height_m=self.floor_camera_height_m,
                camera_pitch_deg=self.floor_camera_pitch_deg,
                color_tol=self.floor_color_tol,
                box_margin=self.floor_box_margin,
            )
        except ValueError as err:
            raise ValueError(f"the floor_* fields (floor_camera_height_m, ...): {err}") from err

    @property
    def needs_free_space(self) -> bool:
        """Whether select_action reads the env's observation.free_space (steer_free_space 'ground_truth')."""
        return self.steer_free_space == "ground_truth"

    @property
    def needs_target_box(self) -> bool:
        """Whether select_action reads the env's observation.target.box (tvbi_boxes or refer_from 'ground_truth')."""
        return "ground_truth" in (self.tvbi_boxes, self.refer_from)

    @property
    def num_commands(self) -> int:
        """Commands integrated into the waypoint targets: the last waypoint's step."""
        return int(self.waypoint_steps[-1])

    def _choice(self, name: str, allowed: tuple) -> None:
        value = getattr(self, name)
        if value not in allowed:
            raise ValueError(f"{name} must be one of {list(allowed)}, got {value!r}")

    # --- LeRobot interface ---
    @property
    def observation_delta_indices(self) -> list[int]:
        return list(range(-(self.history_len - 1), 1))

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.num_commands))

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamWConfig:
        return RefertrackAdamWConfig(
            lr=self.lr_new,
            weight_decay=self.weight_decay,
            grad_clip_norm=self.grad_clip_norm,
            fused=self.optimizer_fused,
        )

    def get_scheduler_preset(self) -> CosineDecayWithWarmupSchedulerConfig:
        return CosineDecayWithWarmupSchedulerConfig(
            num_warmup_steps=self.scheduler_warmup_steps,
            num_decay_steps=self.scheduler_decay_steps,
            peak_lr=self.lr_new,
            decay_lr=self.lr_new * self.scheduler_decay_lr_ratio,
        )

    def set_camera_catalog_features(self, state: bool = True, track_id: bool = False) -> None:
        """The features ``lerobot-train`` would give a policy trained on our datasets, for building one without a
        dataset: the square camera at ``image_size``, the catalog of ``num_slots`` rows (with the robot's measured
        velocity if ``state``, the tracker ids if ``track_id``), and the 3-D velocity action."""
        s, k = self.image_size, self.num_slots
        inputs = {schema.IMAGE_KEY: PolicyFeature(type=FeatureType.VISUAL, shape=(3, s, s))}
        if state:
            inputs[schema.STATE_KEY] = PolicyFeature(type=FeatureType.STATE, shape=(3,))
        inputs[schema.CATALOG_BOXES_KEY] = PolicyFeature(type=FeatureType.STATE, shape=(k, 4))
        inputs[schema.CATALOG_VALID_KEY] = PolicyFeature(type=FeatureType.STATE, shape=(k,))
        if track_id:
            inputs[schema.CATALOG_TRACK_ID_KEY] = PolicyFeature(type=FeatureType.STATE, shape=(k,))
        self.input_features = inputs
        self.output_features = {schema.ACTION_KEY: PolicyFeature(type=FeatureType.ACTION, shape=(3,))}

    def validate_features(self) -> None:
        if not self.input_features:  # not known yet (a bare config): the policy reads the schema keys directly
            return
        if schema.IMAGE_KEY not in self.input_features and self.feature_cache:
            # a feature-cache dataset has no frames; the checkpoint still takes frames at inference
            s = self.image_size
            self.input_features[schema.IMAGE_KEY] = PolicyFeature(type=FeatureType.VISUAL, shape=(3, s, s))
        self.input_features.pop(FEATURE_ROW_KEY, None)  # the cache's row index is read by the preprocessor only
        if schema.IMAGE_KEY not in self.input_features:
            raise ValueError(
                f"refertrack needs the input feature {schema.IMAGE_KEY!r}; got {list(self.input_features)}"
            )
        img = self.input_features[schema.IMAGE_KEY]
        if img.type is not FeatureType.VISUAL:
            raise ValueError(f"{schema.IMAGE_KEY} must be VISUAL, got {img.type}")
        boxes = self.input_features.get(schema.CATALOG_BOXES_KEY)
        if boxes is not None and tuple(boxes.shape) not in ((self.num_slots, 4), (4 * self.num_slots,)):
            raise ValueError(
                f"{schema.CATALOG_BOXES_KEY} has shape {tuple(boxes.shape)}, expected the env's rows "
                f"(num_slots={self.num_slots}, 4) or the dataset's flat ({4 * self.num_slots},)"
            )
        if self.output_features:
            act = self.output_features.get(schema.ACTION_KEY)
            if act is None or tuple(act.shape) != (3,):
                raise ValueError(f"refertrack outputs the (3,) base velocity {schema.ACTION_NAMES}; got {act}")

    @property
    def tokenizer_source(self) -> str:
        """The real tokenizer's id/dir, or "" for the offline word-level one."""
        if self.base_weights == "random":
            return self.tokenizer_name
        return self.tokenizer_name or self.llm_name_or_path

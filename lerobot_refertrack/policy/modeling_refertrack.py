"""RefertrackPolicy: refer to the target with one Refer-CoT token, then decode M waypoints.

Read top to bottom:
1. ``__init__``     the LLM (Qwen3, real by id/dir or tiny from a config), the vision tower, P_bbox (shared by TVBI
                    and the catalog), the TVI indicator, the refer readout (token or pointer), the planner head.
2. ``_prefix``      builds pass 1's embeddings from instruction, catalog, history tokens and the current frame.
3. ``forward``      training: one teacher-forced pass over prefix + [<ped_k>, </reasoning_refer>, <act>];
                    alpha * MSE(waypoints) [nav] + CE(refer) [all] + CE(text) [Refer-QA] (+ aux attribute CE).
4. ``select_action`` streaming, B envs, one step: encode this frame once, pass 1 (prefill, KV cache kept) -> slot,
                    pass 2 (3 new tokens on the cache) -> waypoints -> command = the waypoint at step 1 / dt.
Shapes: B batch, T = H window frames, K slots, D LLM width, C vision channels, M waypoints.

The paper preset follows the reference (../shared/docs/REFERENCE_MODEL.md) wherever the released weights depend on it:
LayerNorm in the TVI/box MLPs, ``act_token`` a parameter, ``null_bbox_emb`` for invalid slots and P_bbox(0) after
<NO_EXIST>, raw time indices, sequential positions; ``refertrack-convert`` maps its checkpoint onto these modules.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
import torch.nn.functional as F
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import nn

from lerobot_refertrack import schema
from lerobot_refertrack.avoid import HeldSteering
from lerobot_refertrack.perception.floor import FloorScan, column_bearings
from lerobot_refertrack.policy import bundle
from lerobot_refertrack.policy.appearance_gate import AppearanceGate
from lerobot_refertrack.policy.augment import refer_crop
from lerobot_refertrack.policy.configuration_refertrack import RefertrackConfig
from lerobot_refertrack.policy.feature_cache import CACHED_COARSE_KEY, CACHED_FINE_KEY
from lerobot_refertrack.policy.free_space import FreeSpaceHead, free_space_loss
from lerobot_refertrack.policy.memory import StreamMemory, pad_with_earliest_box
from lerobot_refertrack.policy.motion_prior import MotionPrior
from lerobot_refertrack.policy.planner import (
    PlannerHead,
    first_command,
    keyframe_weights,
    pick_plan,
    waypoint_targets,
    waypoint_valid,
    waypoints_to_commands,
    winner_take_all,
)
from lerobot_refertrack.policy.sequence import SequenceLayout, build_prefix, sequence_positions
from lerobot_refertrack.policy.tokenizer import (
    ACT,
    CAT_CLOSE,
    CAT_OPEN,
    REFER_CLOSE,
    REFER_OPEN,
    VIS_CLOSE,
    VIS_OPEN,
    build_tokenizer,
    encode_instructions,
    slot_token,
    special_token_ids,
)
from lerobot_refertrack.policy.track_cue import TrackCue, box_iou
from lerobot_refertrack.policy.validation import check_catalog, check_finite, target_box_of
from lerobot_refertrack.policy.vision import VisionTower, boxes_to_square, precision_context, torch_dtype
from lerobot_refertrack.policy.wrong_track import distractor_track
from lerobot_refertrack.sim.instructions import is_first_seen
from lerobot_refertrack.stall import StallRecovery

LANG_TOKENS_KEY = "observation.language.tokens"  # (B, Li) int64, left-padded instruction ids (the preprocessor's)
LANG_MASK_KEY = "observation.language.attention_mask"  # (B, Li) 0/1
NEG = -1e9  # logit of an impossible slot


def llm_dtype(config: RefertrackConfig) -> torch.dtype:
    """The LLM's storage dtype: float32 when it is trained (AdamW's master weights), else ``model_dtype``."""
    return torch.float32 if config.stage == 2 else torch_dtype(config.model_dtype)


def build_llm(config: RefertrackConfig, vocab_size: int) -> nn.Module:
    """Qwen3ForCausalLM by id/dir, or a tiny one from a Qwen3Config.

    The embedding is resized to the tokenizer (``token_vocabulary="reference"``: Qwen3's 151936 padded rows become
    151696, as the released checkpoint has), or only grown if needed (ours). Inside ``bundle.loading_from(folder)``
    with a saved LLM config, the architecture comes from the folder and the weights are left uninitialized
    (``model.safetensors`` fills them): nothing is downloaded.
    """
    from transformers import AutoConfig, Qwen3Config, Qwen3ForCausalLM
    from transformers.initialization import no_init_weights

    saved = bundle.llm_config_dir()
    if saved is not None:
        cfg = AutoConfig.from_pretrained(saved)
        cfg._attn_implementation = config.attn_implementation
        with no_init_weights():
            llm = Qwen3ForCausalLM(cfg)
        llm.tie_weights()  # skipped with the initialization; a tied lm_head is saved once
        llm = llm.to(llm_dtype(config))
    elif config.llm_name_or_path and config.base_weights == "random":
        from lerobot_refertrack.policy.base_configs import base_config

        cfg = base_config(config.llm_name_or_path)
        cfg._attn_implementation = config.attn_implementation
        llm = Qwen3ForCausalLM(cfg).to(llm_dtype(config))
    elif config.llm_name_or_path:
        llm = Qwen3ForCausalLM.from_pretrained(
            config.llm_name_or_path,
            dtype=llm_dtype(config),
            attn_implementation=config.attn_implementation,
        )
    else:
        d, heads = config.tiny_llm_hidden_size, config.tiny_llm_heads
        cfg = Qwen3Config(
            vocab_size=vocab_size,
            hidden_size=d,
            intermediate_size=config.tiny_llm_intermediate_size,
            num_hidden_layers=config.tiny_llm_layers,
            num_attention_heads=heads,
            num_key_value_heads=config.tiny_llm_kv_heads,
            head_dim=d // heads,
            max_position_embeddings=4096,
            tie_word_embeddings=True,
        )
        cfg._attn_implementation = config.attn_implementation
        llm = Qwen3ForCausalLM(cfg).to(llm_dtype(config))
    rows = llm.get_input_embeddings().weight.shape[0]
    # random base weights come with the offline word-level tokenizer: keep the base vocabulary's rows (the size of
    # the real model, 240 rows more than "reference" resizes to) instead of shrinking to that tokenizer
    exact = config.token_vocabulary == "reference" and config.base_weights == "pretrained"
    if rows < vocab_size or (exact and rows != vocab_size):
        llm.resize_token_embeddings(vocab_size)
    return llm


@torch.no_grad()
def init_new_token_rows(llm: nn.Module, new_ids: list[int], cov_scale: float) -> None:
    """Rows ``new_ids`` of the input (and an untied output) embedding := mean of the base rows + diagonal noise.

    The base rows are the ids below the first new id (the tokenizer appends its added tokens); noise std per
    dimension = sqrt(cov_scale * variance of the base rows), the diagonal of transformers' ``mean_resizing``.
    """
    n_old = min(new_ids)
    idx = torch.tensor(new_ids)
    mats = [llm.get_input_embeddings().weight]
    out = llm.get_output_embeddings()
    if out is not None and out.weight.data_ptr() != mats[0].data_ptr():
        mats.append(out.weight)
    for w in mats:
        old = w[:n_old].float()  # (V_old, D)
        mean, std = old.mean(0), (old.var(0) * cov_scale).sqrt()
        rows = mean + torch.randn(len(new_ids), w.shape[1], device=w.device) * std  # (N_new, D)
        w[idx.to(w.device)] = rows.to(w.dtype)


def indicator_mlp(d_in: int, d: int, norm: bool) -> nn.Sequential:
    """Linear(d_in, D) [-> LayerNorm(D), the reference's] -> GELU -> Linear(D, D). Keys 0, (1), 2 | 3."""
    mid = [nn.LayerNorm(d)] if norm else []
    return nn.Sequential(nn.Linear(d_in, d), *mid, nn.GELU(), nn.Linear(d, d))


def time_indices(h: int, mode: str, device: torch.device | None = None) -> torch.Tensor:
    """(H,) time input of the window's frames: "raw" = 0..H-1 (reference), "normalized" = 0..1 (ours)."""
    t = torch.arange(h, device=device, dtype=torch.float32)
    return t if mode == "raw" else t / max(h - 1, 1)


class FrameIndicator(nn.Module):
    """TVI: a learned base + MLP(sin, cos of the view angle) + MLP(time index in the window)."""

    def __init__(self, d: int, norm: bool = False):
        super().__init__()
        self.base = nn.Parameter(torch.zeros(d))
        self.angle_mlp = indicator_mlp(2, d, norm)
        self.time_mlp = indicator_mlp(1, d, norm)

    def forward(self, time_index: torch.Tensor, angle_rad: float) -> torch.Tensor:
        """time_index (T,) (``time_indices``) -> (T, D). The angle is wrapped to [-pi, pi) first."""
        angle_rad = (angle_rad + math.pi) % (2 * math.pi) - math.pi
        a = time_index.new_tensor([math.sin(angle_rad), math.cos(angle_rad)])
        return self.base + self.angle_mlp(a) + self.time_mlp(time_index.unsqueeze(-1))


def _need_track_ids(track_ids: torch.Tensor | None, why: str) -> None:
    """A named error when a switch that reads the tracker ids gets a batch without them."""
    if track_ids is None:
        raise ValueError(
            f"{why} needs the tracker ids {schema.CATALOG_TRACK_ID_KEY!r} in the batch (evt_track and the detector "
            "processor give them); this batch has none"
        )


class RefertrackPolicy(PreTrainedPolicy):
    config_class = RefertrackConfig
    name = "refertrack"

    def __init__(self, config: RefertrackConfig, dataset_stats: dict | None = None, dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        k = config.num_slots
        vocab = config.token_vocabulary
        saved_tok = bundle.tokenizer_dir()
        tok_source = str(saved_tok) if saved_tok is not None else config.tokenizer_source
        self.tokenizer = build_tokenizer(tok_source, config.tiny_vocab or [], k, vocab)
        self.token_ids = special_token_ids(self.tokenizer, k, vocab)
        self.llm = build_llm(config, len(self.tokenizer))
        pretrained_llm = config.llm_name_or_path and config.base_weights == "pretrained"
        if pretrained_llm and bundle.llm_config_dir() is None and config.new_token_init == "mean":
            init_new_token_rows(self.llm, sorted(self.token_ids.values()), config.new_token_init_cov_scale)
        if config.gradient_checkpointing:  # decoder layers recompute their activations in backward (training only)
            self.llm.gradient_checkpointing_enable(gradient_checkpointing_kwargs={"use_reentrant": False})
        d = self.llm.config.hidden_size
        self.d_model = d
        self.vision = VisionTower(config, d)
        self.p_bbox = indicator_mlp(4, d, config.indicator_mlp_norm)  # shared: TVBI + catalog
        self.tvi = FrameIndicator(d, config.indicator_mlp_norm)
        if vocab == "reference":  # the reference's act token: a learned (1, 1, D) parameter, not a vocabulary row
            self.act_token = nn.Parameter(torch.randn(1, 1, d) * 0.02)
        if config.catalog_null_box:  # the box embedding of an invalid catalog slot (the reference's)
            self.null_bbox_emb = nn.Parameter(torch.zeros(d))
        if config.refer_readout == "pointer":
            self.pointer_q = nn.Linear(d, config.pointer_dim)
            self.pointer_k = nn.Linear(d, config.pointer_dim)
        if config.aux_attribute_loss_weight > 0:
            self.attr_head = nn.Linear(d, sum(schema.ATTRIBUTE_CARDINALITY))
        if config.state_input:  # ours: the measured body velocity, added to the act token
            self.p_state = indicator_mlp(3, d, config.indicator_mlp_norm)
        if config.answer_box:  # ours: the chosen row's box, added to the planner's input
            self.act_box = indicator_mlp(4, d, config.indicator_mlp_norm)
        if config.track_cue:  # ours: each catalog row's match with the last referred box, added to its box token
            self.track_cue = TrackCue(d)
        if config.aux_free_space_loss_weight > 0:  # ours: free space per image column from the current frame
            self.free_space_head = FreeSpaceHead(
                self.vision.encoder.out_dim, config.free_space_rows, config.free_space_columns, config.free_space_hidden
            )
        if config.free_space_to_planner:  # ours: that prediction, added to the planner's input
            self.act_free = indicator_mlp(config.free_space_columns, d, config.indicator_mlp_norm)
        self.planner = PlannerHead(d, config.num_waypoints, tuple(config.waypoint_scale))
        if config.planner_modes > 1:  # ours: plans 1..K-1 and a score per plan (plan 0 is self.planner's)
            extra = (config.planner_modes - 1) * config.num_waypoints
            self.planner_alt = PlannerHead(d, extra, tuple(config.waypoint_scale))
            self.planner_score = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, config.planner_modes))
        self.layout = SequenceLayout(
            instr_len=config.max_instruction_tokens,
            num_slots=k,
            history=config.history_len - 1,
            coarse=config.coarse_grid**2,
            fine=config.fine_grid**2,
            refer_cot=config.use_refer_cot,
            no_exist_box=config.catalog_null_box,
        )
        self.register_buffer(
            "slot_vocab_ids",
            torch.tensor(
                [self.token_ids[slot_token(i, vocab)] for i in range(k)] + [self.token_ids[schema.NO_EXIST_TOKEN]]
            ),
            persistent=False,
        )  # (K+1,) vocabulary ids of the K slot tokens (<ped_0..K-1> or <obj_1..K>), <NO_EXIST>
        self._apply_stage()
        self.memory = StreamMemory(config.history_len - 1, keep_frames=config.recompute_history)
        self.last_seen_cx: torch.Tensor | None = None  # (B,) centre x in [0, 1] of the last referred box, NaN: none
        self.last_track_id: torch.Tensor | None = None  # (B,) tracker id of the last referred person, -1: none yet
        self.last_output: dict[str, torch.Tensor] = {}
        self.stall: StallRecovery | None = None  # the running episodes' stall recovery (stall_backout_steps > 0)
        self.steering: HeldSteering | None = None  # the running episodes' held turns (steer_hold_turn)
        self.floor: FloorScan | None = None  # the running episodes' floor-colour votes (steer_free_space "floor")
        self.gate: AppearanceGate | None = None  # the running episodes' appearance templates (refer_gate_min_cos)
        self.lost_steps: torch.Tensor | None = None  # (B,) steps the last referred track id has been out of the catalog
        self.motion: MotionPrior | None = None  # the running episodes' referred-box motion (refer_motion_weight)

    # ------------------------------------------------------------------ precision, saving, loading
    def _autocast(self, device: torch.device):
        """torch.autocast at ``config.dtype`` (bf16/fp16), a no-op at float32. Nests with lerobot-train's own."""
        cache = not (self.training and self.config.gradient_checkpointing)  # see precision_context
        return precision_context(self.config.dtype, device, cache_weights=cache)

    def to_inference_dtype(self) -> RefertrackPolicy:
        """Deploy: store the LLM (all but ~2% of the trained weights) at ``config.dtype``: half its memory, no weight
        casts per call under autocast. Not for training: its float32 master weights are gone. The small new modules
        stay float32 (their LayerNorms need float32 weights on a CPU). At ``dtype=float32`` nothing changes."""
        if self.config.dtype != "float32":
            self.llm.to(torch_dtype(self.config.dtype))
        return self

    def _save_pretrained(self, save_directory: Path, state_dict: dict[str, torch.Tensor] | None = None) -> None:
        """LeRobot's save minus the frozen pretrained encoders, plus the LLM config, tokenizer and encoder configs."""
        from safetensors.torch import save_model

        self.config._save_pretrained(save_directory)
        skip = bundle.unbundled_prefixes(self.config)
        if state_dict is None and not skip:
            save_model(self, str(save_directory / "model.safetensors"))
        else:
            from huggingface_hub import save_torch_state_dict

            sd = self.state_dict() if state_dict is None else state_dict
            sd = {n: t for n, t in sd.items() if not n.startswith(skip)}
            total = sum(t.numel() * t.element_size() for t in sd.values())
            save_torch_state_dict(sd, str(save_directory), max_shard_size=max(total, 1))
        bundle.save(self, Path(save_directory))

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path: str | Path, **kwargs) -> RefertrackPolicy:
        """LeRobot's from_pretrained, the LLM and tokenizer built from the folder (a hub id is fetched whole first)."""
        folder = Path(pretrained_name_or_path)
        if not folder.is_dir():
            from huggingface_hub import snapshot_download

            hub_keys = ("revision", "cache_dir", "token", "force_download", "local_files_only", "proxies")
            hub = {k: kwargs[k] for k in hub_keys if k in kwargs}
            folder = Path(snapshot_download(repo_id=str(pretrained_name_or_path), **hub))
        with bundle.loading_from(folder):
            return super().from_pretrained(folder, **kwargs)

    def _apply_stage(self) -> None:
        if self.config.stage == 1:  # projector only
            self.requires_grad_(False)
            self.vision.projector.requires_grad_(True)

    # ------------------------------------------------------------------ optimizer
    def get_optim_params(self) -> list[dict]:
        groups: dict[str, list] = {"llm": [], "head": [], "new": []}
        for n, p in self.named_parameters():
            if not p.requires_grad:
                continue
            head = n.startswith(("planner.", "planner_alt.", "planner_score."))
            groups["llm" if n.startswith("llm.") else "head" if head else "new"].append(p)
        lr = {"llm": self.config.lr_llm, "head": self.config.lr_head, "new": self.config.lr_new}
        return [{"params": ps, "lr": lr[g]} for g, ps in groups.items() if ps]

    def reset(self) -> None:
        """New episode: clear the streaming memory (history tokens and the referred-box FIFO)."""
        self.memory.reset()
        self.last_output = {}
        self.last_seen_cx = None
        self.last_track_id = None
        self.stall = None  # a fresh stall recovery at the next select_action
        self.steering = None  # fresh held turns at the next select_action (steer_hold_turn)
        self.floor = None  # fresh floor-colour votes at the next select_action (steer_free_space 'floor')
        self.gate = None  # fresh appearance templates at the next step (refer_gate_min_cos)
        self.lost_steps = None
        self.motion = None  # fresh referred-box motion at the next step (refer_motion_weight)

    # ------------------------------------------------------------------ pieces
    def _embed_tokens(self, ids: torch.Tensor) -> torch.Tensor:
        return self.llm.get_input_embeddings()(ids).float()

    def _tok(self, name: str) -> torch.Tensor:
        dev = self.slot_vocab_ids.device
        return self._embed_tokens(torch.tensor(self.token_ids[name], device=dev))  # (D,)

    def _instruction(self, batch: dict, b: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, Li) ids and mask: from the preprocessor's keys, else tokenized here from ``task``."""
        if LANG_TOKENS_KEY in batch:
            ids, mask = batch[LANG_TOKENS_KEY], batch[LANG_MASK_KEY]
            if ids.shape[-1] != self.config.max_instruction_tokens:
                raise ValueError(
                    f"{LANG_TOKENS_KEY} has length {ids.shape[-1]}, expected {self.config.max_instruction_tokens}"
                )
        elif schema.TASK_KEY in batch:
            task = batch[schema.TASK_KEY]
            task = [task] * b if isinstance(task, str) else list(task)
            ids, mask = encode_instructions(self.tokenizer, task, self.config.max_instruction_tokens)
        else:
            raise ValueError(f"batch needs the instruction: {schema.TASK_KEY!r} or {LANG_TOKENS_KEY!r}")
        if ids.shape[0] != b:
            raise ValueError(f"instruction batch size {ids.shape[0]} != image batch size {b}")
        dev = self.slot_vocab_ids.device
        return ids.to(dev).long(), mask.to(dev).long()

    def _time_indicators(self) -> torch.Tensor:
        t = time_indices(self.config.history_len, self.config.time_index, self.slot_vocab_ids.device)  # (H,)
        return self.tvi(t, math.radians(self.config.camera_view_angle_deg))  # (H, D)

    def _act(self) -> torch.Tensor:
        """(D,) the act token: the reference's parameter, or the embedding of <act> (ours)."""
        if self.config.token_vocabulary == "reference":
            return self.act_token.view(-1).float()
        return self._tok(ACT)

    def _positions(self, mask: torch.Tensor) -> torch.Tensor:
        return sequence_positions(mask, self.layout.instr_len, self.config.position_ids)  # (B, L)

    def _prefix(
        self,
        ids: torch.Tensor,  # (B, Li)
        ids_mask: torch.Tensor,  # (B, Li)
        cat_boxes: torch.Tensor,  # (B, K, 4)
        cat_valid: torch.Tensor,  # (B, K)
        cur_fmap: torch.Tensor | None,  # (B, C, g, g); None with cached features (no RoI then)
        image_hw: tuple[int, int],
        hist_coarse: torch.Tensor,  # (B, H-1, c, D)
        hist_boxes: torch.Tensor,  # (B, H-1, 4)
        cur_fine: torch.Tensor | None = None,  # (B, f, D) projected fine tokens; None = from cur_fmap
        cur_image: torch.Tensor | None = None,  # (B, 3, h, w) the current frame, for the pixel crops (roi_crop_hw)
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Pass 1 embeddings (B, L, D), mask (B, L), and the slots' RoI tokens (B, K, D) or None."""
        cfg = self.config
        cat_boxes = cat_boxes * cat_valid.unsqueeze(-1)  # padding rows are zero
        slot_box = self.p_bbox(cat_boxes)  # (B, K, D)
        roi = None
        if cfg.catalog_appearance == "roi":
            sq = boxes_to_square(cat_boxes, *image_hw, cfg.frame_padding)
            roi = self.vision.roi_tokens(cur_fmap, sq, cur_image, cat_boxes)  # (B, K, D)
            slot_box = slot_box + roi
        if cfg.track_cue:
            slot_box = slot_box + self.track_cue(cat_boxes, cat_valid, hist_boxes)  # (B, K, D)
        no_exist_box = None
        if cfg.catalog_null_box:  # the reference: invalid slots hold null_bbox_emb, <NO_EXIST> carries P_bbox(0)
            slot_box = torch.where(cat_valid.unsqueeze(-1) > 0, slot_box, self.null_bbox_emb.float())
            no_exist_box = self.p_bbox(cat_boxes.new_zeros(4))  # (D,)
        tvi = self._time_indicators()  # (H, D)
        hist_ind = tvi[:-1].unsqueeze(0).expand(ids.shape[0], -1, -1)  # (B, H-1, D)
        if cfg.use_tvbi:
            hist_ind = hist_ind + self.p_bbox(hist_boxes)  # TVBI = TVI + P_bbox(b_t)
        tok = {n: self._tok(t) for n, t in (("cat_open", CAT_OPEN), ("cat_close", CAT_CLOSE))}
        tok |= {n: self._tok(t) for n, t in (("vis_open", VIS_OPEN), ("vis_close", VIS_CLOSE))}
        slot_emb = self._embed_tokens(self.slot_vocab_ids)  # (K+1, D)
        embeds, mask = build_prefix(
            self.layout,
            instr=self._embed_tokens(ids),
            instr_mask=ids_mask,
            tok=tok,
            slot_id_emb=slot_emb[:-1],
            slot_box_emb=slot_box,
            slot_valid=cat_valid,
            no_exist_emb=slot_emb[-1],
            hist_indicator=hist_ind,
            hist_coarse=hist_coarse,
            cur_indicator=tvi[-1],
            cur_fine=self.vision.fine_tokens(cur_fmap) if cur_fine is None else cur_fine,
            last_token=self._tok(REFER_OPEN) if cfg.use_refer_cot else self._act(),
            no_exist_box_emb=no_exist_box,
        )
        return embeds, mask, roi

    @staticmethod
    def _chosen(rows: torch.Tensor, slot: torch.Tensor) -> torch.Tensor:
        """(B, K, C) per-slot values, (B,) chosen slot -> (B, C) the chosen row's, zeros for <NO_EXIST> (slot K)."""
        padded = torch.cat([rows, rows.new_zeros(rows.shape[0], 1, rows.shape[-1])], dim=1)  # (B, K+1, C)
        return padded[torch.arange(rows.shape[0], device=slot.device), slot]

    def _answer(
        self,
        slot: torch.Tensor,  # (B,)
        box: torch.Tensor,  # (B, 4) the chosen row's box, zeros for <NO_EXIST>
        roi: torch.Tensor | None,  # (B, K, D) the slots' RoI tokens, or None
        state: torch.Tensor | None,  # (B, D) P_state(measured velocity), or None
    ) -> torch.Tensor:
        """(B,) chosen slot -> (B, 3, D) embeddings of [slot token | <NO_EXIST>, </reasoning_refer>, act].

        ``answer_box``: the slot token also carries P_bbox(box) (+ the chosen row's RoI token), P_bbox(0) for
        <NO_EXIST>; ``state``: added to the act token (``state_input``)."""
        b = slot.shape[0]
        ids = torch.stack([self.slot_vocab_ids[slot], torch.full_like(slot, self.token_ids[REFER_CLOSE])], dim=1)
        words = self._embed_tokens(ids).view(b, 2, -1)  # (B, 2, D)
        if self.config.answer_box:
            carry = self.p_bbox(box)  # (B, D)
            if roi is not None:
                carry = carry + self._chosen(roi, slot)
            words = torch.cat([(words[:, 0] + carry).unsqueeze(1), words[:, 1:]], dim=1)
        act = self._act().view(1, 1, -1).expand(b, 1, -1)  # (B, 1, D)
        if state is not None:
            act = act + state.unsqueeze(1)
        return torch.cat([words, act], dim=1)

    def _plans(
        self, h_act: torch.Tensor, box: torch.Tensor | None, free: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(B, D) hidden state at the act token -> (B, K, M, 3) the K = planner_modes plans and their (B, K) scores
        (None for one plan). With ``answer_box`` the planner also reads the chosen row's (B, 4) box through its own
        MLP, added to the hidden state, and with ``free_space_to_planner`` the (B, F) predicted free space
        (detached: the head learns from its label only)."""
        if self.config.answer_box and box is not None:
            h_act = h_act + self.act_box(box)
        if self.config.free_space_to_planner and free is not None:
            h_act = h_act + self.act_free(free.detach())
        first = self.planner(h_act).unsqueeze(1)  # (B, 1, M, 3)
        if self.config.planner_modes == 1:
            return first, None
        rest = self.planner_alt(h_act).view(first.shape[0], -1, *first.shape[2:])  # (B, K-1, M, 3)
        return torch.cat([first, rest], dim=1), self.planner_score(h_act.float())  # (B, K, M, 3), (B, K)

    def _sent_plan(self, plans: torch.Tensor, scores: torch.Tensor | None) -> torch.Tensor:
        """(B, K, M, 3), (B, K) or None -> (B,) the index of the plan sent: the best-scored (0, the only one, without
        scores), or plan ``planner_send`` when that is set."""
        if scores is None or self.config.planner_send >= 0:
            return torch.full(plans.shape[:1], max(self.config.planner_send, 0), device=plans.device)
        return scores.argmax(-1)

    def _best(self, plans: torch.Tensor, scores: torch.Tensor | None) -> torch.Tensor:
        """(B, K, M, 3), (B, K) or None -> (B, M, 3) the waypoints sent (``_sent_plan``)."""
        return pick_plan(plans, self._sent_plan(plans, scores))

    def _free_space(self, fmap: torch.Tensor | None) -> torch.Tensor | None:
        """(B, C, g, g) the current frame's map -> (B, F) predicted free space in [0, 1] of the range; None if off."""
        if self.config.aux_free_space_loss_weight == 0:
            return None
        if fmap is None:
            raise ValueError(
                "aux_free_space_loss_weight > 0 needs the current frame's feature map; a refertrack-cache-features "
                "dataset holds pooled features only"
            )
        return self.free_space_head(fmap)

    def _state(self, batch: dict[str, torch.Tensor], b: int, device: torch.device) -> torch.Tensor | None:
        """(B, D) P_state of the current frame's measured velocity (``state_input``), else None."""
        if not self.config.state_input:
            return None
        x = self._measured_velocity(batch, b, device, "state_input=True")  # (B, 3)
        read = torch.tensor([n in self.config.state_input_axes for n in schema.STATE_NAMES], device=device)  # (3,)
        if self.training and self.config.state_dropout > 0:  # past-motion dropout: some samples see zeros
            keep = torch.rand(b, 1, device=device) >= self.config.state_dropout  # (B, 1)
            x = x * keep
        return self.p_state(x * read)

    @staticmethod
    def _measured_velocity(batch: dict[str, torch.Tensor], b: int, device: torch.device, needs: str) -> torch.Tensor:
        """(B, 3) the current frame's measured body velocity [vx, vy, wz]; ``needs`` names the switch that reads it."""
        if schema.STATE_KEY not in batch:
            raise ValueError(
                f"{needs} needs {schema.STATE_KEY!r} (the measured body velocity [vx, vy, wz]) in the batch, "
                f"got keys {sorted(batch)}"
            )
        x = batch[schema.STATE_KEY].float().to(device)
        x = x[:, -1] if x.dim() == 3 else x  # a training window (B, T, 3) -> its current frame
        x = x.reshape(b, -1)
        if x.shape[1] != 3:
            raise ValueError(f"{schema.STATE_KEY} must hold 3 values [vx, vy, wz] per sample, got {x.shape[1]}")
        check_finite(x, schema.STATE_KEY)
        return x

    @staticmethod
    def _add_to_last(embeds: torch.Tensor, extra: torch.Tensor | None) -> torch.Tensor:
        """(B, L, D) with (B, D) ``extra`` added to the last token (the act token without Refer-CoT)."""
        if extra is None:
            return embeds
        return torch.cat([embeds[:, :-1], (embeds[:, -1] + extra).unsqueeze(1)], dim=1)

    def _llm(self, embeds, mask, positions, past=None, use_cache=False):
        """Runs the decoder on embeddings. Returns hidden (B, L_new, D) float32 and the cache."""
        out = self.llm.model(
            inputs_embeds=embeds.to(self.llm.dtype),
            attention_mask=mask,
            position_ids=positions,
            past_key_values=past,
            use_cache=use_cache,
        )
        return out.last_hidden_state.float(), out.past_key_values

    def _refer_logits(self, h_query: torch.Tensor, h_prefix: torch.Tensor, cat_valid: torch.Tensor) -> torch.Tensor:
        """(B, D) at <reasoning_refer>, (B, L, D) prefix hidden states -> (B, K+1) logits, invalid slots at NEG."""
        if self.config.refer_readout == "token":
            w = self.llm.get_output_embeddings().weight[self.slot_vocab_ids].float()  # (K+1, D)
            logits = h_query @ w.T  # the LM-head logits restricted to the slot tokens
        else:
            pos = torch.tensor(self.layout.slot_box_positions + [self.layout.no_exist], device=h_prefix.device)
            keys = self.pointer_k(h_prefix[:, pos])  # (B, K+1, P)
            q = self.pointer_q(h_query)  # (B, P)
            logits = torch.einsum("bkp,bp->bk", keys, q) / math.sqrt(q.shape[-1])
        allowed = torch.cat([cat_valid > 0, torch.ones_like(cat_valid[:, :1], dtype=torch.bool)], dim=1)
        return logits.masked_fill(~allowed, NEG)

    # ------------------------------------------------------------------ training
    def forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict]:
        with self._autocast(self.slot_vocab_ids.device):
            return self._forward(batch)

    def _forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict]:
        cfg = self.config
        out = self.predict_window(batch, teacher_slot=True)
        nav = ~out["is_qa"] & ~out["cropped"]  # the rows with the expert's waypoints for what they show
        dev = out["waypoints"].device
        logs: dict[str, float] = {}
        loss = torch.zeros((), device=dev)

        # waypoint MSE at <act>, nav samples only; labels integrated from the next M commands
        actions = batch[schema.ACTION_KEY].float()  # (B, M, 3)
        if actions.dim() == 2:
            actions = actions.unsqueeze(1)
        if actions.shape[1] != cfg.num_commands:
            raise ValueError(
                f"action has {actions.shape[1]} steps, expected {cfg.num_commands} (the last of waypoint_steps="
                f"{list(cfg.waypoint_steps)})"
            )
        target_wp = waypoint_targets(actions, cfg.dt, cfg.waypoint_steps)  # (B, M, 3)
        cmd_pad = batch.get("action_is_pad", torch.zeros(actions.shape[:2], dtype=torch.bool, device=dev))
        valid_wp = waypoint_valid(cmd_pad, cfg.waypoint_steps)  # (B, M)
        counted = valid_wp & nav.unsqueeze(1)  # (B, M) the waypoints of the loss
        w = counted.float().unsqueeze(-1)  # (B, M, 1)
        if cfg.keyframe_weight > 0:
            vel = self._measured_velocity(batch, nav.shape[0], dev, f"keyframe_weight={cfg.keyframe_weight}")
            kw = keyframe_weights(target_wp, vel, counted, cfg.dt, cfg.waypoint_steps, cfg.keyframe_weight)
            w = w * kw.view(-1, 1, 1)  # (B, M, 1); the denominator below stays the count of valid waypoints
        axes = 1 if cfg.waypoint_loss_reduction == "sum_axes" else 3  # paper: summed over (x, y, theta)
        w = w * torch.tensor(cfg.waypoint_axis_weights, device=dev)  # (B, M, 3)
        if cfg.waypoint_step_weights is not None:
            w = w * torch.tensor(cfg.waypoint_step_weights, device=dev).view(1, -1, 1)  # (B, M, 3)
        denom = (counted.sum() * axes).clamp(min=1)
        per_plan = ((out["plans"].float() - target_wp.unsqueeze(1)) ** 2 * w.unsqueeze(1)).sum((2, 3))  # (B, K)
        plan_w, winner = winner_take_all(per_plan, cfg.planner_mode_eps)  # (B, K), (B,)
        loss = loss + cfg.waypoint_loss_weight * (plan_w * per_plan).sum() / denom
        logs["loss_waypoint"] = (per_plan.gather(1, winner[:, None]).sum() / denom).item()  # the nearest plan's
        if out["plan_scores"] is not None:
            fitted = counted.any(1)  # (B,) the rows with a label
            if fitted.any():
                mode_ce = F.cross_entropy(out["plan_scores"][fitted], winner[fitted])
                loss = loss + cfg.planner_mode_loss_weight * mode_ce
                logs["loss_plan_score"] = mode_ce.item()
                logs["plan_score_acc"] = (out["plan_scores"][fitted].argmax(-1) == winner[fitted]).float().mean().item()

        if cfg.use_refer_cot:
            ce = F.cross_entropy(out["refer_logits"], out["slot_label"], reduction="none")  # (B,)
            if cfg.refer_absent_weight > 0:  # <NO_EXIST> with people in view: the hidden target among others
                absent = (out["slot_label"] == cfg.num_slots) & out["people_shown"]  # (B,)
                ce = ce * (1.0 + cfg.refer_absent_weight * absent.float())
            if cfg.refer_declined_weight > 0:  # a shown target the model itself answers with <NO_EXIST>
                refused = out["refer_logits"].detach().argmax(-1) == cfg.num_slots  # (B,)
                declined = (out["slot_label"] < cfg.num_slots) & refused  # (B,)
                ce = ce * (1.0 + cfg.refer_declined_weight * declined.float())
            ce = ce.mean()
            loss = loss + cfg.refer_loss_weight * ce
            logs["loss_refer"] = ce.item()
            logs["refer_acc"] = (out["refer_logits"].argmax(-1) == out["slot_label"]).float().mean().item()
            # text CE, Refer-QA only: full-vocab LM CE on the answer tokens [<ped_k>|<NO_EXIST>, </reasoning_refer>]
            qa = out["is_qa"]
            if qa.any():
                lm_logits = self.llm.lm_head(out["h_answer"][qa].to(self.llm.dtype)).float()  # (Bq, 2, V)
                label = out["slot_label"][qa]
                tgt = torch.stack([self.slot_vocab_ids[label], torch.full_like(label, self.token_ids[REFER_CLOSE])], 1)
                text = F.cross_entropy(lm_logits.flatten(0, 1), tgt.flatten())
                loss = loss + cfg.text_loss_weight * text
                logs["loss_text"] = text.item()
            else:
                logs["loss_text"] = 0.0

        if cfg.aux_attribute_loss_weight > 0 and schema.TARGET_ATTRS_KEY in batch:
            attr = self._last(batch[schema.TARGET_ATTRS_KEY], 1).long()  # (B, A)
            present = out["slot_label"] < cfg.num_slots
            if present.any():
                roi_t = out["roi"][present, out["slot_label"][present]]  # (Bp, D) the target's RoI token
                logits = self.attr_head(roi_t).split(list(schema.ATTRIBUTE_CARDINALITY), dim=-1)
                labels = attr[present]
                terms = [
                    F.cross_entropy(lg, labels[:, i], ignore_index=-1, reduction="sum") for i, lg in enumerate(logits)
                ]
                n = (labels >= 0).sum().clamp(min=1)
                aux = torch.stack(terms).sum() / n
                loss = loss + cfg.aux_attribute_loss_weight * aux
                logs["loss_attr"] = aux.item()
        if cfg.aux_free_space_loss_weight > 0:
            if schema.FREE_SPACE_KEY not in batch:
                raise ValueError(
                    f"aux_free_space_loss_weight={cfg.aux_free_space_loss_weight} needs {schema.FREE_SPACE_KEY!r} in "
                    "the batch (datasets collected since the free-space label; re-collect older ones)"
                )
            label = self._last(batch[schema.FREE_SPACE_KEY], 1).float().to(dev)  # (B, F) metres, -1 unknown
            if label.shape != out["free_space"].shape:
                raise ValueError(
                    f"{schema.FREE_SPACE_KEY} has {label.shape[-1]} columns, expected "
                    f"free_space_columns={cfg.free_space_columns}"
                )
            fs = free_space_loss(out["free_space"], label, nav, cfg.free_space_range_m)
            loss = loss + cfg.aux_free_space_loss_weight * fs
            logs["loss_free_space"] = fs.item()
        logs["loss"] = loss.item()
        return loss, logs

    @staticmethod
    def _last(x: torch.Tensor, base_ndim: int) -> torch.Tensor:
        """The current frame of a windowed (B, T, ...) label, or the label itself if it has no time axis.

        LeRobot's dataset squeezes shape-(1,) features: a windowed one arrives as (B, T), an unwindowed one as (B,).
        """
        if base_ndim == 1 and x.dim() == 2 and x.shape[1] != 1:
            return x[:, -1:]  # (B, T) squeezed window -> (B, 1)
        return x[:, -1] if x.dim() == base_ndim + 2 else x

    def _window(self, batch: dict, key: str, base_ndim: int) -> torch.Tensor:
        """(B, T, ...) with T == H; a missing time axis is an error naming the key."""
        x = batch[key]
        if x.dim() == base_ndim + 1 and self.config.history_len == 1:
            x = x.unsqueeze(1)
        if x.dim() != base_ndim + 2 or x.shape[1] != self.config.history_len:
            raise ValueError(
                f"{key} must have shape (B, H={self.config.history_len}, ...) in training "
                f"(observation_delta_indices), got {tuple(x.shape)}"
            )
        return x

    def _inject_wrong_targets(self, boxes: torch.Tensor, cat: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """boxes (B, H-1, 4); cat (B, H-1, K, 4), valid (B, H-1, K). Some seen boxes -> another person's box or 0."""
        cfg = self.config
        hit = (torch.rand(boxes.shape[:2], device=boxes.device) < cfg.wrong_target_rate) & (boxes.abs().sum(-1) > 0)
        if not hit.any():
            return boxes
        other = valid.bool() & (box_iou(cat, boxes.unsqueeze(2)) < cfg.wrong_target_max_iou)  # (B, H-1, K) others
        scores = torch.rand(other.shape, device=boxes.device).masked_fill(~other, -1.0)
        pick = scores.argmax(-1)  # (B, H-1)
        wrong = torch.gather(cat, 2, pick[..., None, None].expand(-1, -1, 1, 4)).squeeze(2)  # (B, H-1, 4)
        zero = (torch.rand(boxes.shape[:2], device=boxes.device) < cfg.wrong_target_zero_frac) | ~other.any(-1)
        wrong = wrong.masked_fill(zero.unsqueeze(-1), 0.0)
        return torch.where(hit.unsqueeze(-1), wrong, boxes)

    def _wrong_tracks(
        self,
        batch: dict,
        hist_boxes: torch.Tensor,
        cat: torch.Tensor,
        valid: torch.Tensor,
        slot: torch.Tensor,
        rows: torch.Tensor,
    ) -> torch.Tensor:
        """hist_boxes (B, H-1, 4) with ``wrong_track_prob`` of the rows that describe their target following a
        distractor instead (``distractor_track``); cat (B, H, K, 4), valid (B, H, K), slot and rows (B,)."""
        for key in (schema.CATALOG_TRACK_ID_KEY, schema.TASK_KEY):
            if key not in batch:
                raise ValueError(f"wrong_track_prob={self.config.wrong_track_prob} needs {key!r} in the batch")
        task = batch[schema.TASK_KEY]
        task = [task] * len(slot) if isinstance(task, str) else list(task)
        described = torch.tensor([not is_first_seen(x) for x in task], dtype=torch.bool, device=slot.device)
        track_id = self._window(batch, schema.CATALOG_TRACK_ID_KEY, 1)  # (B, H, K)
        boxes, swapped = distractor_track(cat, valid, track_id, slot, rows & described, self.config.wrong_track_prob)
        return torch.where(swapped.view(-1, 1, 1), boxes, hist_boxes)

    def _driver_history(self, batch: dict, hist_boxes: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """hist_boxes (B, H-1, 4) with ``driver_history_prob`` of ``rows`` (B,) reading the recorded driver's queue
        (schema.TVBI_BOX_KEY) instead."""
        if schema.TVBI_BOX_KEY not in batch:
            raise ValueError(
                f"driver_history_prob={self.config.driver_history_prob} needs {schema.TVBI_BOX_KEY!r} in the batch "
                "(datasets collected before that column: collect them again)"
            )
        queued = self._window(batch, schema.TVBI_BOX_KEY, 1).float()[:, :-1]  # (B, H-1, 4)
        check_finite(queued, schema.TVBI_BOX_KEY)
        drawn = rows & (torch.rand(rows.shape, device=rows.device) < self.config.driver_history_prob)  # (B,)
        return torch.where(drawn.view(-1, 1, 1), queued.to(hist_boxes.device), hist_boxes)

    def predict_window(self, batch: dict[str, torch.Tensor], teacher_slot: bool = True) -> dict[str, torch.Tensor]:
        """The batched pass over a training window. Slot in the action pass: the label (teacher forcing)."""
        cfg = self.config
        cat_all = self._window(batch, schema.CATALOG_BOXES_KEY, 2).float()  # (B, T, K, 4)
        valid_all = self._window(batch, schema.CATALOG_VALID_KEY, 1).float()  # (B, T, K)
        check_catalog(cat_all, valid_all, cfg.num_slots, schema.CATALOG_BOXES_KEY)
        b, t = cat_all.shape[:2]
        dev = cat_all.device
        ids, ids_mask = self._instruction(batch, b)

        is_qa = torch.zeros(b, dtype=torch.bool, device=dev)
        if schema.SAMPLE_IS_QA_KEY in batch:
            is_qa = self._last(batch[schema.SAMPLE_IS_QA_KEY], 1).view(b) > 0.5
        slot_label = self._last(batch[schema.TARGET_SLOT_KEY], 1).view(b).long()  # (B,)
        box_window = (
            self._window(batch, schema.TARGET_BOX_KEY, 1).float() if schema.TARGET_BOX_KEY in batch else None
        )  # (B, T, 4)
        cropped = torch.zeros(b, dtype=torch.bool, device=dev)

        # A Refer-QA row's window shows one still image, so its history tokens are its current frame's coarse
        # tokens: its history frames are not encoded at all (most of a tiny training step is encoding history).
        cur_fine = None
        if CACHED_FINE_KEY in batch:  # a refertrack-cache-features dataset: no frames, pooled features
            cur_fine, window_coarse = self._cached_tokens(batch, b, t)  # (B, f, D), (B, T, c, D)
            hist_coarse = window_coarse[:, :-1].clone()
            hist_coarse[is_qa] = window_coarse[is_qa, -1:].expand(-1, t - 1, -1, -1)
            cur_fmap, cur_image, image_hw = None, None, (cfg.image_size, cfg.image_size)
        else:
            images = self._window(batch, schema.IMAGE_KEY, 3).float()  # (B, T, 3, h, w)
            check_finite(images, schema.IMAGE_KEY)
            if self.training and cfg.refer_crop_prob > 0:
                images, cat_all, valid_all, box_window, cropped = refer_crop(
                    images,
                    cat_all,
                    valid_all,
                    box_window,
                    slot_label.clamp(0, cfg.num_slots),  # out-of-range labels fail below, with their message
                    ~is_qa,
                    cfg.refer_crop_prob,
                    cfg.refer_crop_scale,
                    cfg.refer_crop_min_visible,
                )
            image_hw = tuple(images.shape[-2:])
            cur_image = images[:, -1]  # (B, 3, h, w)
            cur_fmap = self.vision.encode(cur_image)  # (B, C, g, g)
            hist_coarse = self.vision.coarse_tokens(cur_fmap).unsqueeze(1).repeat(1, t - 1, 1, 1)  # (B, T-1, c, D)
            nav = ~is_qa
            if nav.any() and t > 1:
                # History frames: with history_encoder_grad off (tiny), the encoder learns from the current frame
                # only, which cuts most of its backward cost; the projector still learns from every frame.
                with torch.set_grad_enabled(torch.is_grad_enabled() and cfg.history_encoder_grad):
                    hist_fmap = self.vision.encode(images[nav, :-1].flatten(0, 1))  # (Bn*(T-1), C, g, g)
                hist_coarse[nav] = self.vision.coarse_tokens(hist_fmap).view(-1, t - 1, *hist_coarse.shape[2:])

        # history target boxes from the labels; padded frames (before the episode start) are "not seen", and so is
        # the whole history of a Refer-QA row (its "episode" is questions about one still image, not a track)
        if box_window is not None:
            hist_boxes = box_window[:, :-1]  # (B, H-1, 4)
            if self.training and cfg.wrong_track_prob > 0:
                hist_boxes = self._wrong_tracks(batch, hist_boxes, cat_all, valid_all, slot_label, ~is_qa)
            if self.training and cfg.driver_history_prob > 0:
                hist_boxes = self._driver_history(batch, hist_boxes, ~is_qa)
            pad = batch.get(f"{schema.TARGET_BOX_KEY}_is_pad", batch.get(f"{schema.IMAGE_KEY}_is_pad"))
            if pad is not None:
                hist_boxes = hist_boxes.masked_fill(pad[:, :-1].bool().unsqueeze(-1), 0.0)
            hist_boxes = hist_boxes.masked_fill(is_qa[:, None, None], 0.0)
            if pad is not None and cfg.history_box_padding == "earliest":
                hist_boxes = pad_with_earliest_box(hist_boxes, pad[:, :-1].bool())
            if self.training and cfg.wrong_target_rate > 0:
                hist_boxes = self._inject_wrong_targets(hist_boxes, cat_all[:, :-1], valid_all[:, :-1])
            if self.training and cfg.history_dropout > 0:
                blank = torch.rand(b, device=dev) < cfg.history_dropout  # (B,) whole histories -> "not seen"
                hist_boxes = hist_boxes.masked_fill(blank[:, None, None], 0.0)
        else:
            hist_boxes = torch.zeros(b, t - 1, 4, device=dev)

        embeds, mask, roi = self._prefix(
            ids,
            ids_mask,
            cat_all[:, -1],
            valid_all[:, -1],
            cur_fmap,
            image_hw,
            hist_coarse,
            hist_boxes,
            cur_fine=cur_fine,
            cur_image=cur_image,
        )
        if ((slot_label < 0) | (slot_label > cfg.num_slots)).any():
            raise ValueError(f"{schema.TARGET_SLOT_KEY} must be in [0, K={cfg.num_slots}], got {slot_label.tolist()}")
        bad = (slot_label < cfg.num_slots) & (
            valid_all[:, -1].gather(1, slot_label.clamp(max=cfg.num_slots - 1)[:, None])[:, 0] == 0
        )
        if bad.any():
            raise ValueError(
                f"{schema.TARGET_SLOT_KEY} points at an invalid (padding) catalog row: {slot_label[bad].tolist()}"
            )
        # the label also without Refer-CoT: the attribute loss reads the target's RoI row
        result = {"is_qa": is_qa, "cropped": cropped, "roi": roi, "slot_label": slot_label}
        result["people_shown"] = valid_all[:, -1].sum(-1) > 0  # (B,) the current catalog holds someone
        state = self._state(batch, b, dev)
        free = result["free_space"] = self._free_space(cur_fmap)  # (B, F) or None
        if not cfg.use_refer_cot:
            hidden, _ = self._llm(self._add_to_last(embeds, state), mask, self._positions(mask))
            result["plans"], result["plan_scores"] = self._plans(hidden[:, -1], None, free)
            result["waypoints"] = self._best(result["plans"], result["plan_scores"])  # (B, M, 3)
            return result

        box = self._chosen(cat_all[:, -1] * valid_all[:, -1].unsqueeze(-1), slot_label)  # (B, 4)
        full = torch.cat([embeds, self._answer(slot_label, box, roi, state)], dim=1)  # (B, L+3, D)
        full_mask = torch.cat([mask, torch.ones(b, 3, dtype=mask.dtype, device=dev)], dim=1)
        hidden, _ = self._llm(full, full_mask, self._positions(full_mask))
        lp = self.layout.length
        result["refer_logits"] = self._refer_logits(hidden[:, lp - 1], hidden[:, :lp], valid_all[:, -1])
        result["plans"], result["plan_scores"] = self._plans(hidden[:, -1], box, free)  # (B, K, M, 3), (B, K)
        result["waypoints"] = self._best(result["plans"], result["plan_scores"])  # (B, M, 3)
        result["h_answer"] = hidden[:, lp - 1 : lp + 1]  # states predicting [<ped_k>, </reasoning_refer>]
        return result

    def _cached_tokens(self, batch: dict, b: int, t: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The feature cache's pooled features -> projected fine (B, f, D) and the window's coarse (B, T, c, D)."""
        cfg = self.config
        fine = batch[CACHED_FINE_KEY].float()
        coarse = batch[CACHED_COARSE_KEY].float()
        f, c = cfg.fine_grid**2, cfg.coarse_grid**2
        if cfg.catalog_appearance != "none":
            raise ValueError("cached features carry no feature grid for RoI pooling: set catalog_appearance='none'")
        if fine.dim() != 3 or fine.shape[:2] != (b, f) or coarse.shape[:3] != (b, t, c):
            raise ValueError(
                f"cached features must be {CACHED_FINE_KEY} (B={b}, {f}, C) and {CACHED_COARSE_KEY} "
                f"(B={b}, H={t}, {c}, C), got {tuple(fine.shape)} and {tuple(coarse.shape)}"
            )
        check_finite(fine, CACHED_FINE_KEY)
        check_finite(coarse, CACHED_COARSE_KEY)
        return self.vision.projector(fine), self.vision.projector(coarse)

    # ------------------------------------------------------------------ streaming inference
    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, torch.Tensor], **kwargs) -> torch.Tensor:
        """One streaming step; returns the M commands (B, M, 3) recovered from the waypoints."""
        waypoints, stop = self._step(batch)
        cmds = waypoints_to_commands(waypoints, self.config.dt, self.config.waypoint_steps)
        return cmds.masked_fill(stop[:, None, None], 0.0)

    @torch.no_grad()
    def select_action(self, batch: dict[str, torch.Tensor], **kwargs) -> torch.Tensor:
        """One streaming step for B envs: the (B, 3) base velocity [vx, vy, wz], the waypoint at step
        ``command_horizon`` / (its time); 1 = the paper's step-1 waypoint / dt."""
        waypoints, stop = self._step(batch)
        cfg = self.config
        cmd = first_command(waypoints, cfg.dt, cfg.waypoint_steps, cfg.command_horizon)  # (B, 3)
        cmd = cmd.masked_fill(stop[:, None], 0.0)
        if cfg.refer_centre_gain > 0:  # servo the referred box towards the image centre (IBVS's yaw law)
            box = self.last_output["plan_box"]  # (B, 4) normalized xyxy
            referred = self.last_output["plan_slot"] < cfg.num_slots  # (B,) not <NO_EXIST>
            bearing = ((box[:, 0] + box[:, 2]) / 2 - 0.5) * math.radians(cfg.free_space_hfov_deg)  # (B,) rad, + right
            servo = -cfg.refer_centre_gain * bearing  # (B,) rad/s
            base = cmd[:, 2] if cfg.refer_centre_mode == "add" else torch.zeros_like(cmd[:, 2])  # "replace": servo
            cmd[:, 2] = torch.where(referred, base + servo, cmd[:, 2])
        nobody = (self.last_output["plan_slot"] == cfg.num_slots) & cfg.use_refer_cot  # (B,) planned on <NO_EXIST>
        if cfg.fallback_turn_rate > 0:  # search: turn towards the side the target was last seen on
            side = torch.sign(0.5 - self.last_seen_cx).nan_to_num(0.0)  # (B,) +1 left (wz > 0), 0 never seen
            cmd[:, 2] = torch.where(nobody & (side != 0), cfg.fallback_turn_rate * side, cmd[:, 2])
        if cfg.fallback_max_speed > 0:  # nobody referred: no runaway on the base's own speed
            capped = cmd[:, :2].clamp(-cfg.fallback_max_speed, cfg.fallback_max_speed)  # (B, 2) vx, vy
            cmd[:, :2] = torch.where(nobody[:, None], capped, cmd[:, :2])
        steering = cfg.steering()
        if steering is not None:  # a drive into what the free-space scan shows turns onto free floor (avoid.py)
            scan = self._scan(batch, cmd.shape[0])  # (B, F) metres
            bearings = column_bearings(cfg.free_space_columns, cfg.free_space_hfov_deg)  # (F,) the scan's columns
            if self.steering is None or self.steering.batch_size != cmd.shape[0] or self.steering.config != steering:
                self.steering = HeldSteering(steering, cmd.shape[0])
            sent, steered = self.steering(cmd.detach().cpu().numpy(), scan.cpu().numpy(), bearings)  # (B, 3), (B,)
            cmd = torch.as_tensor(sent, dtype=cmd.dtype, device=cmd.device)
            self.last_output["steered"] = torch.as_tensor(steered)
        rec = cfg.stall_recovery()
        if rec is not None:  # back out of a wall or furniture that holds the base (stall.py)
            measured = self._measured_velocity(
                batch, cmd.shape[0], cmd.device, f"stall_backout_steps={rec.backout_steps}"
            )
            if self.stall is None or self.stall.batch_size != cmd.shape[0] or self.stall.config != rec:
                self.stall = StallRecovery(rec, cmd.shape[0])
            sent = self.stall(cmd.detach().cpu().numpy(), measured.cpu().numpy())  # (B, 3)
            cmd = torch.as_tensor(sent, dtype=cmd.dtype, device=cmd.device)
        return cmd

    def _scan(self, batch: dict[str, torch.Tensor], b: int) -> torch.Tensor:
        """The (B, F) free-space scan in metres that the steering reads: the head's prediction of this step, or the
        batch's observation.free_space (steer_free_space 'ground_truth'), checked."""
        cfg = self.config
        if cfg.steer_free_space == "predicted":
            return self.last_output["free_space_m"].float()
        if cfg.steer_free_space == "floor":
            return self._floor_scan(batch, b)
        if schema.FREE_SPACE_KEY not in batch:
            raise ValueError(
                f"steer_free_space='ground_truth' needs {schema.FREE_SPACE_KEY!r} in the batch (evt_track gives it "
                f"with --env.expose_free_space=true), got keys {sorted(batch)}"
            )
        scan = torch.as_tensor(batch[schema.FREE_SPACE_KEY]).float()
        scan = scan.unsqueeze(0) if scan.dim() == 1 and b == 1 else scan  # one env's (F,)
        if scan.shape != (b, cfg.free_space_columns) or not torch.isfinite(scan).all() or (scan < 0).any():
            raise ValueError(
                f"{schema.FREE_SPACE_KEY} must be (B={b}, free_space_columns={cfg.free_space_columns}) finite metres "
                f">= 0, got shape {tuple(scan.shape)}"
            )
        return scan

    def _floor_scan(self, batch: dict[str, torch.Tensor], b: int) -> torch.Tensor:
        """(B, F) metres where the floor's colour ends in each column of this frame (perception/floor.py); the
        floor colour's votes live per env until reset()."""
        if self.floor is None or self.floor.batch_size != b or self.floor.config != self.config.floor_scan():
            self.floor = FloorScan(self.config.floor_scan(), b)
        images, cat, valid = self._frame(batch)  # (B, 3, h, w), (B, K, 4), (B, K)
        scan = torch.as_tensor(self.floor(images.cpu().numpy(), cat.cpu().numpy(), valid.cpu().numpy()))  # (B, F)
        self.last_output["floor_scan_m"] = scan
        return scan

    def _step(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        with self._autocast(self.slot_vocab_ids.device):
            waypoints, stop = self._stream_step(batch)
        return waypoints.float(), stop

    def _frame(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """This streaming step's checked (B, 3, h, w) images in [0, 1], (B, K, 4) catalog and (B, K) validity (an
        unbatched frame and catalog get B = 1)."""
        images = batch[schema.IMAGE_KEY].float()
        if images.dim() == 3:
            images = images.unsqueeze(0)
        if images.dim() != 4 or images.shape[1] != 3:
            raise ValueError(f"{schema.IMAGE_KEY} must be (B, 3, h, w) at inference, got {tuple(images.shape)}")
        check_finite(images, schema.IMAGE_KEY)
        cat = batch[schema.CATALOG_BOXES_KEY].float().to(images.device)
        valid = batch.get(schema.CATALOG_VALID_KEY)
        valid = (cat.abs().sum(-1) > 0).float() if valid is None else valid.float().to(images.device)
        cat = cat.unsqueeze(0) if cat.dim() == 2 else cat  # an unbatched (K, 4) catalog
        valid = valid.unsqueeze(0) if valid.dim() == 1 else valid
        check_catalog(cat, valid, self.config.num_slots, schema.CATALOG_BOXES_KEY)
        return images, cat, valid

    def _stream_step(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        cfg = self.config
        images, cat, valid = self._frame(batch)
        b, dev = images.shape[0], images.device
        track_ids = batch.get(schema.CATALOG_TRACK_ID_KEY)  # (B, K) tracker ids, -1 for padding; None: no tracker
        track_ids = None if track_ids is None else track_ids.to(dev).long().view(b, -1)
        gate_cos = None  # (B,) the appearance gate's cosines (refer_gate_min_cos)
        reid_cos = None  # (B, K) every row's cosine to the template (refer_reid_weight)
        motion = None  # (B, K) every row's nearness to the referred box's predicted place (refer_motion_weight)
        true_box = None  # (B, 4) the env's target row, read once for tvbi_boxes and refer_from 'ground_truth'
        if cfg.needs_target_box:
            why = "tvbi_boxes='ground_truth'" if cfg.tvbi_boxes == "ground_truth" else "refer_from='ground_truth'"
            hint = ": evt_track gives it with --env.expose_target_box=true"
            true_box = target_box_of(batch, b, schema.TARGET_BOX_KEY, why, hint).to(dev)
        ids, ids_mask = self._instruction(batch, b)
        self.memory.check_batch(b)

        fmap = self.vision.encode(images)  # (B, C, g, g): this frame, encoded once
        coarse_now = self.vision.coarse_tokens(fmap)  # (B, c, D), pushed into the window after this step
        if self.memory.empty:
            self.memory.start(coarse_now, images)
        hist_coarse = self.memory.coarse  # (B, H-1, c, D), reused, never recomputed
        if cfg.recompute_history and self.memory.history > 0:  # naive baseline: re-encode every history frame
            frames = self.memory.frames.flatten(0, 1)
            hist_coarse = self.vision.coarse_tokens(self.vision.encode(frames)).view(
                b, self.memory.history, -1, self.d_model
            )
        embeds, mask, roi = self._prefix(
            ids,
            ids_mask,
            cat,
            valid,
            fmap,
            tuple(images.shape[-2:]),
            hist_coarse,
            self.memory.history_boxes(cfg.history_box_padding),
            cur_image=images,
        )
        positions = self._positions(mask)
        k = cfg.num_slots
        state = self._state(batch, b, dev)
        free = self._free_space(fmap)  # (B, F) or None
        if cfg.use_refer_cot:
            hidden, past = self._llm(embeds, mask, positions, use_cache=cfg.use_kv_cache)  # pass 1: prefill
            logits = self._refer_logits(hidden[:, -1], hidden, valid)  # (B, K+1), restricted to valid + NO_EXIST
            logits, reid_cos = self._reid_bonus(self._track_bonus(logits, track_ids, valid), roi, valid)
            logits, motion = self._motion_bonus(logits, cat, valid)
            logits = torch.cat([logits[:, :k], logits[:, k:] + cfg.refer_none_bias], dim=1)  # <NO_EXIST> offset
            plan_only = cfg.refer_override_scope == "plan"  # the hold / correction moves the waypoints' answer only
            slot = logits.argmax(-1) if plan_only else self._hold(logits.argmax(-1), track_ids, valid, motion)
            slot, gate_cos = self._appearance_gate(slot, roi, track_ids)
            slot = self._switch_delay(slot, track_ids, valid)
            plan_slot = self._hold(slot, track_ids, valid, motion) if plan_only else slot  # (B,) what is planned on
            if cfg.refer_from == "ground_truth":
                plan_slot = self._fixed_slot(plan_slot, self._true_slot(true_box, cat, valid))
                if not plan_only:  # the correction is the referral too
                    slot = plan_slot
            rows = cat * valid.unsqueeze(-1)  # (B, K, 4), zeros for padding
            box = self._chosen(rows, slot)  # (B, 4) the referred row, zeros for <NO_EXIST>
            plan_box = self._chosen(rows, plan_slot)  # (B, 4) the row the waypoints are planned on
            if self.motion is not None:
                self.motion.update(slot < k, box)
            answer = self._answer(plan_slot, plan_box, roi, state)  # (B, 3, D)
            mask2 = torch.cat([mask, torch.ones(b, 3, dtype=mask.dtype, device=dev)], dim=1)
            if cfg.use_kv_cache:  # pass 2: only the 3 new tokens on the cached prefix
                pos2 = positions[:, -1:] + torch.arange(1, 4, device=dev)
                h2, _ = self._llm(answer, mask2, pos2, past=past, use_cache=True)
            else:  # full recompute of prefix + answer
                full = torch.cat([embeds, answer], dim=1)
                h2, _ = self._llm(full, mask2, self._positions(mask2))
            plans, scores = self._plans(h2[:, -1], plan_box, free)  # (B, K, M, 3), (B, K) or None
        else:
            hidden, _ = self._llm(self._add_to_last(embeds, state), mask, positions)
            plans, scores = self._plans(hidden[:, -1], None, free)  # (B, K, M, 3), (B, K) or None
            logits = None
            slot = torch.full((b,), k, dtype=torch.long, device=dev)
            box = batch.get(schema.TARGET_BOX_KEY)  # oracle boxes if given, else "not seen"
            box = torch.zeros(b, 4, device=dev) if box is None else box.float().to(dev).view(b, 4)
            plan_slot, plan_box = slot, box
        sent_plan = self._sent_plan(plans, scores)  # (B,)
        waypoints = pick_plan(plans, sent_plan)  # (B, M, 3)
        stop = (plan_slot == k) & cfg.fallback_stop & cfg.use_refer_cot  # nobody to plan on
        # the ablation "TVBI from ground-truth boxes": the FIFO gets the target's true box, not the referred row
        fifo_box = true_box if cfg.tvbi_boxes == "ground_truth" else box  # (B, 4), zeros for not seen / <NO_EXIST>
        self.memory.push(coarse_now, fifo_box, images)
        cx = 0.5 * (box[:, 0] + box[:, 2])  # (B,) the referred box's centre x
        if self.last_seen_cx is None or self.last_seen_cx.shape != cx.shape:
            self.last_seen_cx = torch.full_like(cx, float("nan"))
        self.last_seen_cx = torch.where(slot < k, cx, self.last_seen_cx)  # (B,) kept through <NO_EXIST>
        self.last_output = {"slot": slot, "box": box, "waypoints": waypoints, "refer_logits": logits, "stop": stop}
        # (B,), (B, 4): the row the waypoints were planned on, and its box (the referral's unless refer_override_scope)
        self.last_output.update(plan_slot=plan_slot, plan_box=plan_box)
        self.last_output["tvbi_box"] = fifo_box  # (B, 4) what the queue received (schema.TVBI_BOX_KEY in DAgger)
        if scores is not None:  # planner_modes > 1: every plan, its score and the one sent
            self.last_output.update(plans=plans, plan_scores=scores, plan_sent=sent_plan)
        if gate_cos is not None:
            self.last_output["gate_cos"] = gate_cos  # (B,) NaN: no referral or no template yet
        if reid_cos is not None:
            self.last_output["reid_cos"] = reid_cos  # (B, K) NaN: padding or no template yet
        if motion is not None:
            self.last_output["motion_score"] = motion  # (B, K) in [0, 1], NaN: padding or no live prediction
        if free is not None:
            self.last_output["free_space_m"] = free * cfg.free_space_range_m  # (B, F) metres
        if track_ids is not None:  # the tracker id of the chosen person, -1 for <NO_EXIST>
            chosen = self._track_id_of(slot, track_ids)  # (B,)
            self.last_output["track_id"] = chosen
            if self.last_track_id is None or self.last_track_id.shape != chosen.shape:
                self.last_track_id = torch.full_like(chosen, -1)
            self.last_track_id = torch.where(chosen >= 0, chosen, self.last_track_id)  # kept through <NO_EXIST>
        return waypoints, stop

    @staticmethod
    def _track_id_of(slot: torch.Tensor, track_ids: torch.Tensor) -> torch.Tensor:
        """(B,) the tracker id of each referred row, -1 for <NO_EXIST> (slot K); track_ids (B, K)."""
        b = slot.shape[0]
        tid = torch.cat([track_ids, track_ids.new_full((b, 1), -1)], dim=1)  # (B, K+1)
        return tid[torch.arange(b, device=slot.device), slot]

    def _hold(
        self, slot: torch.Tensor, track_ids: torch.Tensor | None, valid: torch.Tensor, motion: torch.Tensor | None
    ) -> torch.Tensor:
        """(B,) argmax slots -> the same with each <NO_EXIST> answer (slot K) moved to the row that continues the
        last referral (``refer_hold``): the row holding the last referred tracker id, or the row of the highest
        (B, K) ``motion`` score when it reaches ``refer_hold_min_score``; unchanged where there is none or when off."""
        cfg, k = self.config, valid.shape[1]
        if cfg.refer_hold == "off":
            return slot
        if cfg.refer_hold == "track":
            _need_track_ids(track_ids, "refer_hold='track'")
            if self.last_track_id is None:  # the episode's first step: nothing referred yet
                return slot
            row_score = self._last_track_rows(track_ids, valid).float()  # (B, K) 1 on the held track
            min_score = 1.0
        else:
            row_score = torch.nan_to_num(motion, nan=0.0)  # (B, K) 0 for padding or no live prediction
            min_score = cfg.refer_hold_min_score
        best, row = row_score.max(-1)  # (B,), (B,)
        return torch.where((slot == k) & (best >= min_score), row, slot)

    def _switch_delay(self, slot: torch.Tensor, track_ids: torch.Tensor | None, valid: torch.Tensor) -> torch.Tensor:
        """(B,) referred slots -> the same with a change of track set to <NO_EXIST> while the last referred id has
        been out of the catalog for at most ``refer_switch_delay_steps`` steps (unchanged when that is 0)."""
        n = self.config.refer_switch_delay_steps
        if n == 0:
            return slot
        _need_track_ids(track_ids, f"refer_switch_delay_steps={n}")
        if self.last_track_id is None:  # the episode's first step: nothing referred yet
            return slot
        k = valid.shape[1]
        last = self.last_track_id.to(slot.device)  # (B,) -1: nobody referred yet
        present = self._last_track_rows(track_ids, valid).any(1)  # (B,) the last referred track is in view
        if self.lost_steps is None or self.lost_steps.shape != last.shape:
            self.lost_steps = torch.zeros_like(last)
        self.lost_steps = torch.where(present | (last < 0), 0, self.lost_steps.to(slot.device) + 1)
        chosen = self._track_id_of(slot, track_ids)  # (B,) -1 for <NO_EXIST>
        hold = (slot < k) & (last >= 0) & (chosen != last) & ~present & (self.lost_steps <= n)
        return torch.where(hold, torch.full_like(slot, k), slot)

    def _appearance_gate(
        self, slot: torch.Tensor, roi: torch.Tensor | None, track_ids: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(B,) referred slots -> the same with the referrals the appearance gate declines set to <NO_EXIST>, and
        the (B,) cosines to the templates (``refer_gate_min_cos``; unchanged and None when it and
        ``refer_reid_weight``, which needs the same templates, are 0)."""
        cfg = self.config
        if cfg.refer_gate_min_cos == 0 and cfg.refer_reid_weight == 0:
            return slot, None
        keep = None  # (B,) the referral continues the last referred track (refer_gate_keep_track)
        if cfg.refer_gate_keep_track:
            _need_track_ids(track_ids, "refer_gate_keep_track=True")
        if cfg.refer_gate_keep_track and self.last_track_id is not None:
            last = self.last_track_id.to(slot.device)
            keep = (self._track_id_of(slot, track_ids) == last) & (last >= 0)  # (B,)
        return self._gate(slot.shape[0])(slot, roi, keep)

    def _gate(self, b: int) -> AppearanceGate:
        """The running episodes' appearance templates, made anew when the gate's fields or the batch size change."""
        cfg = self.config
        args = (cfg.refer_gate_min_cos, cfg.refer_gate_template_steps, b)
        if self.gate is None or (self.gate.min_cos, self.gate.template_steps, self.gate.batch_size) != args:
            self.gate = AppearanceGate(*args)
        return self.gate

    def _reid_bonus(
        self, logits: torch.Tensor, roi: torch.Tensor | None, valid: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(B, K+1) refer logits plus ``refer_reid_weight`` * (cosine to the template - ``refer_reid_center``) on
        each valid row whose env's template is complete, and the (B, K) cosines (unchanged and None when the weight
        is 0)."""
        cfg = self.config
        if cfg.refer_reid_weight == 0:
            return logits, None
        cos = self._gate(logits.shape[0]).row_cosines(roi, valid)  # (B, K), NaN: padding or no template yet
        bonus = torch.nan_to_num(cfg.refer_reid_weight * (cos - cfg.refer_reid_center), nan=0.0)
        return self._add_to_rows(logits, bonus), cos

    def _motion_bonus(
        self, logits: torch.Tensor, cat: torch.Tensor, valid: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(B, K+1) refer logits plus ``refer_motion_weight`` * (each valid row's motion score minus
        ``refer_motion_center``) while its env's prediction of the referred box is live, and the (B, K) scores
        (unchanged and None when the weight is 0 and ``refer_hold`` does not read the scores)."""
        cfg = self.config
        if cfg.refer_motion_weight == 0 and cfg.refer_hold != "motion":
            return logits, None
        b = logits.shape[0]
        if self.motion is None or self.motion.batch_size != b:
            self.motion = cfg.motion_prior(b)
        score = self.motion.row_scores(cat, valid)  # (B, K), NaN: padding or no live prediction
        bonus = torch.nan_to_num(cfg.refer_motion_weight * (score - cfg.refer_motion_center), nan=0.0)
        return self._add_to_rows(logits, bonus), score

    @staticmethod
    def _add_to_rows(logits: torch.Tensor, per_row: torch.Tensor) -> torch.Tensor:
        """(B, K+1) refer logits plus (B, K) values on the catalog rows; <NO_EXIST> (the last column) unchanged."""
        return logits + torch.cat([per_row, per_row.new_zeros(per_row.shape[0], 1)], dim=1).to(logits.dtype)

    def _true_slot(self, true: torch.Tensor, cat: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """(B,) the valid catalog row equal to the ground-truth target box ``true`` (B, 4), K (<NO_EXIST>) when that
        box is zeros or in no row (``refer_from='ground_truth'``)."""
        b, k = cat.shape[0], self.config.num_slots
        seen = true.abs().sum(-1, keepdim=True) > 0  # (B, 1)
        same = (cat == true[:, None]).all(-1) & (valid > 0) & seen  # (B, K)
        return torch.where(same.any(-1), same.float().argmax(-1), torch.full((b,), k, device=cat.device))

    def _fixed_slot(self, slot: torch.Tensor, true: torch.Tensor) -> torch.Tensor:
        """(B,) the model's referred slots with the wrong ones of the kinds in ``refer_fix`` replaced by the true
        slots ``true`` (B,), K meaning <NO_EXIST> in both."""
        k, kinds = self.config.num_slots, self.config.refer_fix_kinds()
        shown = true < k  # (B,) the target is in a row
        wrong = {
            "declined": shown & (slot == k),
            "other_shown": shown & (slot < k) & (slot != true),
            "other_hidden": ~shown & (slot < k),
        }
        fix = torch.stack([wrong[kind] for kind in sorted(kinds)]).any(0)  # (B,)
        return torch.where(fix, true, slot)

    def _track_bonus(self, logits: torch.Tensor, track_ids: torch.Tensor | None, valid: torch.Tensor) -> torch.Tensor:
        """(B, K+1) refer logits plus ``refer_track_bonus`` on the valid row holding the last referred tracker id."""
        bonus = self.config.refer_track_bonus
        if bonus == 0 or self.last_track_id is None or track_ids is None:
            return logits
        same = self._last_track_rows(track_ids, valid)  # (B, K)
        return self._add_to_rows(logits, bonus * same.to(logits.dtype))

    def _last_track_rows(self, track_ids: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """(B, K) whether each valid row holds the tracker id referred to last (none while nobody was referred);
        track_ids (B, K), and ``last_track_id`` set."""
        last = self.last_track_id.to(track_ids.device)[:, None]  # (B, 1) -1: nobody referred yet
        return (track_ids == last) & (last >= 0) & (valid > 0)

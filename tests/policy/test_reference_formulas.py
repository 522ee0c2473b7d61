"""The paper preset's arithmetic against the reference's formulas (../shared/docs/REFERENCE_MODEL.md), by hand.

Each test writes the reference's formula out in plain torch on the policy's own weights and compares.
"""

import math

import torch
import torch.nn.functional as F
from reference_checkpoint import BASE_CONFIG, HISTORY, MODEL_CONFIG, K

from lerobot_refertrack.convert.cli import target_config
from lerobot_refertrack.policy import RefertrackConfig, RefertrackPolicy
from lerobot_refertrack.policy.memory import pad_with_earliest_box
from lerobot_refertrack.policy.modeling_refertrack import time_indices
from lerobot_refertrack.policy.planner import first_command, waypoint_targets, waypoints_to_commands
from lerobot_refertrack.policy.sequence import sequence_positions
from lerobot_refertrack.policy.tokenizer import build_tokenizer, default_tiny_vocab, special_tokens
from lerobot_refertrack.policy.vision import boxes_to_square, fuse_grids, pad_to_square

REF_STEPS = (0, 1, 2, 3, 5, 6, 7, 8)


def _policy(seed: int = 0) -> RefertrackPolicy:
    torch.manual_seed(seed)
    return RefertrackPolicy(target_config({**MODEL_CONFIG, "alpha_xy": 0.8}, BASE_CONFIG, "cpu")).eval()


def _ref_mlp(seq: torch.nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """The reference's Linear(in, D) -> LayerNorm(D) -> GELU -> Linear(D, D), from the weights at indices 0, 1, 3."""
    lin0, ln, lin3 = seq[0], seq[1], seq[3]
    h = x @ lin0.weight.T + lin0.bias
    h = F.layer_norm(h, (h.shape[-1],), ln.weight, ln.bias, eps=1e-5)
    h = 0.5 * h * (1 + torch.erf(h / math.sqrt(2)))  # nn.GELU(): the exact (erf) form
    return h @ lin3.weight.T + lin3.bias


def _prefix(policy, boxes, valid, hist_boxes, n_instr=None):
    cfg = policy.config
    b = boxes.shape[0]
    li = cfg.max_instruction_tokens
    ids = torch.full((b, li), 5, dtype=torch.long)
    mask = torch.ones(b, li, dtype=torch.long)
    if n_instr is not None:
        mask[:, : li - n_instr] = 0
    g = cfg.image_size // cfg.tiny_vit_patch_size
    fmap = torch.randn(b, policy.vision.encoder.out_dim, g, g)
    coarse = torch.randn(b, cfg.history_len - 1, cfg.coarse_grid**2, policy.d_model)
    with torch.no_grad():
        return policy._prefix(ids, mask, boxes, valid, fmap, (cfg.image_size,) * 2, coarse, hist_boxes)


def test_tvbi_is_the_reference_formula_of_box_and_raw_frame_number():
    policy = _policy()
    tvi = policy.tvi
    box_px = torch.tensor([96.0, 48.0, 192.0, 336.0])  # xyxy pixels of a 384 frame
    hist = torch.zeros(1, HISTORY, 4)
    hist[0, 1] = box_px / 384  # history frame 1 saw the target; frame 0 and 2 did not (zero box)
    embeds, _, _ = _prefix(policy, torch.zeros(1, K, 4), torch.zeros(1, K), hist)
    lay = policy.layout
    with torch.no_grad():
        yaw = _ref_mlp(tvi.angle_mlp, torch.tensor([math.sin(0.0), math.cos(0.0)]))
        for t in range(HISTORY):
            want = (
                tvi.base + yaw + _ref_mlp(tvi.time_mlp, torch.tensor([float(t)])) + _ref_mlp(policy.p_bbox, hist[0, t])
            )
            got = embeds[0, lay.vis_open + 1 + t * (1 + lay.coarse)]
            torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
        cur = tvi.base + yaw + _ref_mlp(tvi.time_mlp, torch.tensor([float(HISTORY)]))  # the current frame: TVI only
        torch.testing.assert_close(embeds[0, lay.current_indicator], cur, rtol=1e-5, atol=1e-5)


def test_catalog_slots_null_box_and_the_no_exist_zero_box():
    policy = _policy()
    boxes = torch.tensor([[[0.1, 0.2, 0.3, 0.9], [0.0, 0.0, 0.0, 0.0], [0.5, 0.1, 0.8, 0.7], [0.0, 0.0, 0.0, 0.0]]])
    valid = torch.tensor([[1.0, 0.0, 1.0, 0.0]])
    embeds, mask, _ = _prefix(policy, boxes, valid, torch.zeros(1, HISTORY, 4))
    lay = policy.layout
    emb = policy.llm.get_input_embeddings().weight
    tok = policy.token_ids
    with torch.no_grad():
        for k in range(K):
            torch.testing.assert_close(embeds[0, lay.slot_id(k)], emb[tok[f"<obj_{k + 1}>"]])  # 1-based slot tokens
            want = _ref_mlp(policy.p_bbox, boxes[0, k]) if valid[0, k] else policy.null_bbox_emb
            torch.testing.assert_close(embeds[0, lay.slot_id(k) + 1], want, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(embeds[0, lay.no_exist], emb[tok["<NO_EXIST>"]])
        torch.testing.assert_close(
            embeds[0, lay.no_exist + 1], _ref_mlp(policy.p_bbox, torch.zeros(4)), atol=1e-5, rtol=0
        )
        torch.testing.assert_close(embeds[0, lay.no_exist + 2], emb[tok["</cat>"]])
    assert mask[0, lay.slot_id(1)] == 0 and mask[0, lay.slot_id(1) + 1] == 0 and mask[0, lay.no_exist + 1] == 1


def test_rope_positions_run_over_masked_slots():
    policy = _policy()
    valid = torch.tensor([[1.0, 0.0, 0.0, 1.0]])
    _, mask, _ = _prefix(policy, torch.rand(1, K, 4).sort(-1).values, valid, torch.zeros(1, HISTORY, 4))
    pos = policy._positions(mask)
    assert torch.equal(pos[0], torch.arange(mask.shape[1]))  # 0..L-1, masked slots counted (the reference)
    ours = sequence_positions(mask, policy.layout.instr_len, "from_mask")
    assert ours[0, -1] == mask.shape[1] - 1 - 4  # ours skips the 2 masked slots' 4 tokens
    # a left-padded instruction (a batch row shorter than the longest) starts at 0 like the reference's unpadded one
    _, mask2, _ = _prefix(policy, torch.zeros(1, K, 4), torch.zeros(1, K), torch.zeros(1, HISTORY, 4), n_instr=5)
    pos2 = policy._positions(mask2)
    li = policy.layout.instr_len
    assert torch.equal(pos2[0, li - 5 :], torch.arange(mask2.shape[1] - li + 5))


def test_act_token_is_a_parameter_and_pass_two_ends_with_it():
    policy = _policy()
    assert "<act>" not in policy.token_ids and "<act>" not in policy.tokenizer.get_vocab()
    ans = policy._answer(torch.tensor([2, K]), torch.zeros(2, 4), None, None)  # (B, 3, D): <obj_3> | <NO_EXIST>,
    # </reasoning_refer>, act_token
    emb = policy.llm.get_input_embeddings().weight
    with torch.no_grad():
        torch.testing.assert_close(ans[0, 0], emb[policy.token_ids["<obj_3>"]])
        torch.testing.assert_close(ans[1, 0], emb[policy.token_ids["<NO_EXIST>"]])
        torch.testing.assert_close(ans[:, 1], emb[policy.token_ids["</reasoning_refer>"]].expand(2, -1))
        torch.testing.assert_close(ans[:, 2], policy.act_token.view(1, -1).expand(2, -1))


def test_the_27_added_tokens_and_the_vocabulary_resize(tmp_path):
    from transformers import Qwen3Config, Qwen3ForCausalLM

    from lerobot_refertrack.policy.tokenizer import _tiny_tokenizer

    new = special_tokens(20, "reference")
    want = [f"<obj_{i}>" for i in range(1, 21)] + ["<NO_EXIST>", "<cat>", "</cat>", "<vis>", "</vis>"]
    assert new == want + ["<reasoning_refer>", "</reasoning_refer>"] and len(new) == 27
    plain = _tiny_tokenizer(tuple(default_tiny_vocab()))
    tok = build_tokenizer("", default_tiny_vocab(), 20, "reference")
    assert len(tok) == len(plain) + 27
    assert [tok.convert_tokens_to_ids(t) for t in new] == list(range(len(plain), len(plain) + 27))  # in this order

    # an LLM with spare embedding rows (Qwen3-4B has 151936 for 151669 tokens) is resized to the tokenizer exactly
    llm = Qwen3ForCausalLM(
        Qwen3Config(
            vocab_size=len(plain) + 300,
            hidden_size=32,
            intermediate_size=64,
            num_hidden_layers=1,
            num_attention_heads=2,
            num_key_value_heads=1,
            head_dim=16,
            tie_word_embeddings=True,
        )
    )
    llm.save_pretrained(tmp_path / "llm")
    plain.save_pretrained(tmp_path / "llm")
    cfg = target_config(
        MODEL_CONFIG | {"max_candidates": 20}, BASE_CONFIG | {"llm_name_or_path": str(tmp_path / "llm")}, "cpu"
    )
    policy = RefertrackPolicy(cfg)
    assert policy.llm.get_input_embeddings().weight.shape[0] == len(plain) + 27
    assert policy.llm.get_output_embeddings().weight.shape[0] == len(plain) + 27
    old = llm.get_input_embeddings().weight[: len(plain)]
    assert torch.equal(policy.llm.get_input_embeddings().weight[: len(plain)], old)


def test_history_is_31_frames_plus_the_current_one():
    cfg = RefertrackConfig(device="cpu")  # the paper preset
    assert cfg.history_len == 32 and cfg.observation_delta_indices == list(range(-31, 1))
    t = time_indices(cfg.history_len, cfg.time_index)
    assert t[:-1].tolist() == list(range(31)) and t[-1] == 31  # raw: history 0..30, the current frame 31
    assert (cfg.dino_name_or_path, cfg.vision_fusion) == ("facebook/dinov3-vits16-pretrain-lvd1689m", "dino_siglip")
    assert cfg.waypoint_steps == REF_STEPS and tuple(cfg.waypoint_scale) == (0.8, 0.8, 1.572)
    tiny = RefertrackConfig(preset="tiny", device="cpu")  # ours, unchanged
    assert tiny.waypoint_steps == tuple(range(1, 9)) and tiny.token_vocabulary == "ours"
    assert time_indices(tiny.history_len, tiny.time_index)[-1] == 1.0


def test_planner_waypoints_are_the_reference_poses_from_the_origin():
    gen = torch.Generator().manual_seed(0)
    cmds = torch.randn(8, 3, generator=gen) * 0.5
    x = y = th = 0.0
    poses = [(0.0, 0.0, 0.0)]  # the reference integrates from the origin: pose 0 is the origin itself
    for vx, vy, wz in cmds.tolist():
        x += (vx * math.cos(th) - vy * math.sin(th)) * 0.1
        y += (vx * math.sin(th) + vy * math.cos(th)) * 0.1
        th += wz * 0.1
        poses.append((x, y, th))
    want = torch.tensor([poses[s] for s in REF_STEPS])  # steps [0, 1, 2, 3, 5, 6, 7, 8]: step 4 skipped
    got = waypoint_targets(cmds, 0.1, REF_STEPS)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(first_command(got, 0.1, REF_STEPS), cmds[0], rtol=1e-5, atol=1e-5)  # wp[1] / 0.1
    back = waypoints_to_commands(got, 0.1, REF_STEPS)  # 8 commands; 4 and 5 averaged over the skipped step
    assert back.shape == (8, 3)
    torch.testing.assert_close(back[:3], cmds[:3], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(back[5:], cmds[5:], rtol=1e-4, atol=1e-5)


def test_planner_scale_is_tanh_times_alpha():
    policy = _policy()
    h = torch.randn(2, policy.d_model)
    net = policy.planner.net
    with torch.no_grad():
        z = F.layer_norm(h, (h.shape[-1],), net[0].weight, net[0].bias, eps=1e-5)
        z = F.gelu(net[1](z))
        z = net[5](F.gelu(net[3](z)))
        want = torch.tanh(z).view(2, 8, 3) * torch.tensor([0.8, 0.8, 1.572])
        torch.testing.assert_close(policy.planner(h), want, rtol=1e-5, atol=1e-6)


def test_vision_centred_padding_pooling_and_order():
    img = torch.arange(8.0).view(1, 1, 4, 2).expand(1, 3, 4, 2) + 1  # h=4, w=2
    sq = pad_to_square(img, "center")
    assert sq.shape[-2:] == (4, 4) and torch.equal(sq[0, 0, :, 1:3], img[0, 0]) and sq[..., [0, 3]].abs().sum() == 0
    torch.testing.assert_close(
        boxes_to_square(torch.tensor([0.0, 0.0, 1.0, 1.0]), 4, 2, "center"), torch.tensor([0.25, 0.0, 0.75, 1.0])
    )
    g_s, g_d = torch.randn(1, 2, 27, 27), torch.randn(1, 3, 24, 24)
    fused = fuse_grids(g_s, g_d, "dino_siglip")
    assert fused.shape == (1, 5, 24, 24) and torch.equal(fused[:, :3], g_d)  # [DINO | SigLIP]
    for i, j in ((0, 0), (7, 13), (23, 23)):  # adaptive average windows: [floor(i*27/24), ceil((i+1)*27/24))
        r0, r1 = (i * 27) // 24, -(-((i + 1) * 27) // 24)
        c0, c1 = (j * 27) // 24, -(-((j + 1) * 27) // 24)
        torch.testing.assert_close(fused[0, 3:, i, j], g_s[0, :, r0:r1, c0:c1].mean((-1, -2)))


def test_dinov3_grid_drops_cls_and_registers_and_comes_first():
    policy = _policy()
    enc = policy.vision.encoder
    frames = torch.rand(2, 3, 32, 32)
    with torch.no_grad():
        grid = enc(frames)  # (N, Cd + Cs, 4, 4)
        x_d = (frames - enc.dino_mean) / enc.dino_std
        tokens = enc.dino(pixel_values=x_d).last_hidden_state  # CLS + 4 registers + 16 patches
    assert tokens.shape[1] == 1 + 4 + 16 and grid.shape == (2, 8 + 16, 4, 4)
    torch.testing.assert_close(grid[:, :8], tokens[:, 5:].transpose(1, 2).reshape(2, 8, 4, 4))


def test_history_box_padding_repeats_the_earliest_seen_box():
    b1, b2 = torch.tensor([0.1, 0.1, 0.3, 0.5]), torch.tensor([0.2, 0.1, 0.4, 0.6])
    boxes = torch.stack([torch.zeros(4), torch.zeros(4), torch.zeros(4), b1, b2]).unsqueeze(0)  # (1, 5, 4)
    pad = torch.tensor([[True, True, False, False, False]])
    out = pad_with_earliest_box(boxes, pad)
    assert torch.equal(out[0, 0], b1) and torch.equal(out[0, 1], b1)  # padding: the earliest seen box
    assert torch.equal(out[0, 2:], boxes[0, 2:])  # real rows unchanged, an unseen real frame keeps zeros
    assert torch.equal(pad_with_earliest_box(torch.zeros(1, 3, 4), pad[:, :3]), torch.zeros(1, 3, 4))

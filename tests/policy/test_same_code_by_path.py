"""The real loading code (vision_backbone=hf, models by path) runs the same policy code as the tiny preset."""

import torch
from refertrack_testlib import INSTRUCTIONS, episode, save_base_models, tiny_config, window_batch

from lerobot_refertrack import schema
from lerobot_refertrack.policy import RefertrackPolicy

K, H, M = 4, 3, 4


def test_models_load_by_path_and_run(tmp_path):
    torch.manual_seed(0)
    llm, sig, dino = save_base_models(tmp_path)
    cfg = tiny_config(
        num_slots=K,
        history_len=H,
        num_waypoints=M,
        vision_backbone="hf",
        llm_name_or_path=str(tmp_path / "llm"),
        siglip_name_or_path=str(tmp_path / "siglip"),
        dino_name_or_path=str(tmp_path / "dino"),
        freeze_vision_encoders=True,
        attn_implementation="sdpa",
    )
    policy = RefertrackPolicy(cfg)
    # the weights are the saved ones, the embedding was not shrunk, the encoders are frozen
    emb, base = policy.llm.get_input_embeddings().weight, llm.get_input_embeddings().weight
    new_ids = sorted(policy.token_ids.values())
    n_old = new_ids[0]  # the special tokens were appended after the base vocabulary
    assert emb.shape == base.shape and torch.equal(emb[:n_old], base[:n_old])
    # the new tokens' rows start at the base rows' mean (+ noise of 1e-5 x their variance), not at Qwen's spare rows
    mean = base[:n_old].mean(0)
    assert (emb[new_ids] - mean).abs().max() < 0.05 * base[:n_old].std()
    assert (base[new_ids] - mean).abs().max() > 0.1 * base[:n_old].std()
    assert not torch.equal(emb[new_ids[0]], emb[new_ids[1]])  # the noise tells them apart
    assert torch.equal(
        policy.vision.encoder.siglip.vision_model.embeddings.patch_embedding.weight,
        sig.vision_model.embeddings.patch_embedding.weight,
    )
    assert policy.vision.encoder.out_dim == 32 + 16
    assert not any(p.requires_grad for p in policy.vision.encoder.parameters())
    assert policy.token_ids["<act>"] < llm.get_input_embeddings().weight.shape[0]

    ep = episode(0, H + 1, 2, K)
    ep["images"] = torch.nn.functional.pad(ep["images"], (0, 0, 0, 8))  # non-square frames: 40 x 32, padded inside
    batch = window_batch(ep, H, H, ep["slots"], M, INSTRUCTIONS)
    loss, logs = policy.forward(batch)
    loss.backward()
    assert torch.isfinite(loss) and "loss_refer" in logs
    assert policy.vision.projector[1].weight.grad is not None
    policy.eval().reset()
    act = policy.select_action(
        {
            schema.IMAGE_KEY: ep["images"][0],
            schema.CATALOG_BOXES_KEY: ep["boxes"][0],
            schema.CATALOG_VALID_KEY: ep["valid"][0],
            schema.TASK_KEY: INSTRUCTIONS,
        }
    )
    assert act.shape == (2, 3) and torch.isfinite(act).all()

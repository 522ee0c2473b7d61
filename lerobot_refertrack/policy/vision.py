"""Vision: frame encoders (SigLIP + DINO, or a small CNN), grid pooling, RoI pooling and the projector.

Every encoder maps frames (N, 3, h, w) in [0, 1] to a feature grid (N, C, g, g) over the padded square frame; the
encoders normalize their own inputs. Grid pooling (adaptive average) gives the fine (current) and coarse (history)
tokens; RoI pooling gives one overlap-weighted feature per box (ours: ``catalog_appearance="roi"``).

Reference arithmetic (paper preset): frames padded to a square with black borders *centred* and resized *bicubic*;
DINOv3's grid (CLS and 4 registers dropped) concatenated *before* SigLIP's, SigLIP average-pooled to DINO's grid
(27x27 -> 24x24 at 384 px). Ours (tiny): padding at the bottom/right, bilinear, [SigLIP | DINO] with DINO resized.
"""

from __future__ import annotations

import contextlib
import math

import torch
import torch.nn.functional as F
from torch import nn
from torchvision.ops import roi_align

from lerobot_refertrack.policy.configuration_refertrack import RefertrackConfig

_DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}


def torch_dtype(name: str) -> torch.dtype:
    return _DTYPES[name]


def precision_context(dtype: str, device: torch.device | str, cache_weights: bool = True):
    """torch.autocast at ``dtype`` ("bfloat16"/"float16") on ``device``'s type; a no-op at "float32".

    ``cache_weights=False`` recasts a float32 weight at each use instead of keeping its low-precision copy until the
    context exits (with gradient checkpointing, 8 GB of bf16 LLM copies otherwise live through the backward)."""
    if dtype == "float32":
        return contextlib.nullcontext()
    return torch.autocast(device_type=torch.device(device).type, dtype=torch_dtype(dtype), cache_enabled=cache_weights)


def _pad_offsets(h: int, w: int, padding: str) -> tuple[int, int]:
    """Left and top padding (pixels) that make an (h, w) frame square: "corner" = 0, "center" = half, floored."""
    if padding not in ("center", "corner"):
        raise ValueError(f"frame_padding must be 'center' or 'corner', got {padding!r}")
    s = max(h, w)
    return ((s - w) // 2, (s - h) // 2) if padding == "center" else (0, 0)


def pad_to_square(images: torch.Tensor, padding: str = "corner") -> torch.Tensor:
    """(N, 3, h, w) -> (N, 3, s, s), s = max(h, w), zero (black) borders: bottom/right ("corner") or centred."""
    h, w = images.shape[-2:]
    s = max(h, w)
    if h == w:
        return images
    left, top = _pad_offsets(h, w, padding)
    return F.pad(images, (left, s - w - left, top, s - h - top))


def boxes_to_square(boxes: torch.Tensor, h: int, w: int, padding: str = "corner") -> torch.Tensor:
    """Normalized xyxy boxes of an (h, w) frame -> normalized to the padded (s, s) square. (..., 4)."""
    s = float(max(h, w))
    left, top = _pad_offsets(h, w, padding)
    scale = boxes.new_tensor([w / s, h / s, w / s, h / s])
    shift = boxes.new_tensor([left / s, top / s, left / s, top / s])
    return boxes * scale + shift


def prepare_frames(images: torch.Tensor, size: int, padding: str = "corner", resize: str = "bilinear") -> torch.Tensor:
    """(N, 3, h, w) float [0, 1] -> (N, 3, size, size): pad to a square, then resize (antialiased when shrinking)."""
    if resize not in ("bicubic", "bilinear"):
        raise ValueError(f"resize_mode must be 'bicubic' or 'bilinear', got {resize!r}")
    sq = pad_to_square(images, padding)
    if sq.shape[-1] != size:
        sq = F.interpolate(sq, size=(size, size), mode=resize, align_corners=False, antialias=True)
        if resize == "bicubic":
            sq = sq.clamp(0.0, 1.0)  # bicubic overshoots; pixels stay in [0, 1] as an 8-bit image would
    return sq


def conv_stack(channels: tuple[int, ...], strides: tuple[int, ...]) -> nn.Sequential:
    """RGB in, then one 3x3 conv-GroupNorm-GELU layer per (channels, stride) pair."""
    layers, c_in = [], 3
    for c_out, stride in zip(channels, strides):
        layers += [nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1), nn.GroupNorm(math.gcd(8, c_out), c_out)]
        layers.append(nn.GELU())
        c_in = c_out
    return nn.Sequential(*layers)


class CnnEncoder(nn.Module):
    """Small CNN (ours, for the tiny from-scratch setup): conv-GroupNorm-GELU layers; 128 px -> 16x16 map."""

    def __init__(self, config: RefertrackConfig):
        super().__init__()
        self.net = conv_stack(config.cnn_channels, config.cnn_strides)
        self.out_dim = config.cnn_channels[-1]
        self.mean, self.std = config.cnn_image_mean, config.cnn_image_std

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        return self.net((frames - self.mean) / self.std)  # (N, C, g, g)


def _vit_grid(hidden: torch.Tensor, size: int, patch: int) -> torch.Tensor:
    """(N, L, C) ViT output -> (N, C, g, g), dropping the leading CLS/register tokens."""
    g = size // patch
    n_prefix = hidden.shape[1] - g * g
    if n_prefix < 0:
        raise ValueError(f"ViT output has {hidden.shape[1]} tokens, fewer than its {g}x{g} patch grid")
    return hidden[:, n_prefix:].transpose(1, 2).reshape(hidden.shape[0], hidden.shape[2], g, g)


class HfEncoder(nn.Module):
    """SigLIP + DINO (v2 or v3) through transformers, by id/dir, or tiny ones built from configs (empty ids)."""

    def __init__(self, config: RefertrackConfig):
        super().__init__()
        from transformers import (
            AutoConfig,
            AutoModel,
            Dinov2Config,
            DINOv3ViTConfig,
            SiglipVisionConfig,
            SiglipVisionModel,
        )

        dtype = torch_dtype(config.model_dtype)
        if config.base_weights == "random" and config.siglip_name_or_path:  # architecture only (benchmarks)
            from lerobot_refertrack.policy.base_configs import base_config

            self.siglip = SiglipVisionModel(base_config(config.siglip_name_or_path)).to(dtype)
        elif config.siglip_name_or_path:
            self.siglip = SiglipVisionModel.from_pretrained(config.siglip_name_or_path, dtype=dtype)
        else:
            self.siglip = SiglipVisionModel(
                SiglipVisionConfig(
                    hidden_size=config.tiny_vit_hidden_size,
                    intermediate_size=2 * config.tiny_vit_hidden_size,
                    num_hidden_layers=config.tiny_vit_layers,
                    num_attention_heads=config.tiny_vit_heads,
                    image_size=config.image_size,
                    patch_size=config.tiny_vit_patch_size,
                )
            ).to(dtype)
        if config.base_weights == "random" and config.dino_name_or_path:
            from lerobot_refertrack.policy.base_configs import base_config

            dino_cfg = base_config(config.dino_name_or_path)
            self.dino = AutoModel.from_config(dino_cfg).to(dtype)
        elif config.dino_name_or_path:
            dino_cfg = AutoConfig.from_pretrained(config.dino_name_or_path)
            self.dino = AutoModel.from_pretrained(config.dino_name_or_path, dtype=dtype)
        else:
            tiny = dict(
                hidden_size=config.tiny_dino_hidden_size,
                intermediate_size=2 * config.tiny_dino_hidden_size,
                num_hidden_layers=config.tiny_vit_layers,
                num_attention_heads=config.tiny_vit_heads,
                image_size=config.image_size,
                patch_size=config.tiny_vit_patch_size,
            )
            if config.tiny_dino_family == "dinov3":  # ViT-S/16's layout: CLS + 4 registers + patches
                dino_cfg = DINOv3ViTConfig(**tiny, num_register_tokens=4)
            else:
                dino_cfg = Dinov2Config(**tiny)
            self.dino = AutoModel.from_config(dino_cfg).to(dtype)
        self.fusion = config.vision_fusion
        self.size = config.image_size
        self.siglip_patch = self.siglip.config.patch_size
        self.dino_patch = dino_cfg.patch_size
        self.out_dim = self.siglip.config.hidden_size + dino_cfg.hidden_size
        self.register_buffer("siglip_mean", torch.tensor(config.siglip_image_mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("siglip_std", torch.tensor(config.siglip_image_std).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("dino_mean", torch.tensor(config.dino_image_mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("dino_std", torch.tensor(config.dino_image_std).view(1, 3, 1, 1), persistent=False)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        dtype = next(self.siglip.parameters()).dtype
        x_s = ((frames - self.siglip_mean) / self.siglip_std).to(dtype)
        x_d = ((frames - self.dino_mean) / self.dino_std).to(dtype)
        g_s = _vit_grid(self.siglip(pixel_values=x_s).last_hidden_state, self.size, self.siglip_patch)  # (N,Cs,g,g)
        g_d = _vit_grid(self.dino(pixel_values=x_d).last_hidden_state, self.size, self.dino_patch)  # (N,Cd,g',g')
        return fuse_grids(g_s.float(), g_d.float(), self.fusion)


def fuse_grids(g_s: torch.Tensor, g_d: torch.Tensor, fusion: str) -> torch.Tensor:
    """SigLIP (N, Cs, g, g) and DINO (N, Cd, g', g') grids -> one (N, Cs + Cd, ., .) grid.

    "dino_siglip" (reference): [DINO | SigLIP] on DINO's grid, SigLIP adaptive-average-pooled to it (27 -> 24).
    "siglip_dino" (ours): [SigLIP | DINO] on SigLIP's grid, DINO bilinearly resized to it.
    """
    if fusion == "dino_siglip":
        if g_s.shape[-2:] != g_d.shape[-2:]:
            g_s = F.adaptive_avg_pool2d(g_s, g_d.shape[-2:])
        return torch.cat([g_d, g_s], dim=1)  # (N, Cd + Cs, g', g')
    if fusion != "siglip_dino":
        raise ValueError(f"vision_fusion must be 'dino_siglip' or 'siglip_dino', got {fusion!r}")
    if g_d.shape[-2:] != g_s.shape[-2:]:
        g_d = F.interpolate(g_d, size=g_s.shape[-2:], mode="bilinear", align_corners=False)
    return torch.cat([g_s, g_d], dim=1)  # (N, Cs + Cd, g, g)


def grid_pool(fmap: torch.Tensor, grid: int) -> torch.Tensor:
    """(N, C, g, g) -> (N, grid*grid, C) tokens, row-major, by adaptive average pooling."""
    return F.adaptive_avg_pool2d(fmap, grid).flatten(2).transpose(1, 2)


def roi_pool(fmap: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """Overlap-weighted mean of the grid cells inside each box. fmap (N, C, g, g), boxes (N, K, 4) -> (N, K, C).

    A cell's weight is its intersection area with the box; a zero-area box gets a zero feature.
    """
    g = fmap.shape[-1]
    edges = torch.arange(g + 1, device=fmap.device, dtype=fmap.dtype) / g  # (g+1,)
    lo, hi = edges[:-1], edges[1:]  # (g,)
    b = boxes.to(fmap.dtype)
    ox = (torch.minimum(b[..., 2:3], hi) - torch.maximum(b[..., 0:1], lo)).clamp(min=0)  # (N, K, g)
    oy = (torch.minimum(b[..., 3:4], hi) - torch.maximum(b[..., 1:2], lo)).clamp(min=0)  # (N, K, g)
    w = oy[..., :, None] * ox[..., None, :]  # (N, K, g_y, g_x)
    w = w / w.sum(dim=(-1, -2), keepdim=True).clamp(min=1e-12)
    return torch.einsum("nkyx,ncyx->nkc", w, fmap)


class RoiCropEncoder(nn.Module):
    """Pixel crops of the catalog boxes (ours, ``roi_crop_hw``): each box cut from the frame by torchvision's
    ``roi_align`` at (h, w), then 3x3 conv-GroupNorm-GELU layers (the last strided by 2), flattened so the layout
    stays (top over bottom), and a linear map to the model width. That map starts at zero, so a checkpoint without
    crops fine-tunes from exactly its own outputs."""

    def __init__(self, config: RefertrackConfig, d_model: int):
        super().__init__()
        self.crop_hw = tuple(config.roi_crop_hw)
        chans = tuple(config.roi_crop_channels)
        self.net = conv_stack(chans, (1,) * (len(chans) - 1) + (2,))
        h, w = self.crop_hw
        self.out = nn.Linear(chans[-1] * ((h + 1) // 2) * ((w + 1) // 2), d_model)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        self.mean, self.std = config.cnn_image_mean, config.cnn_image_std

    def forward(self, images: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
        """images (N, 3, h, w) in [0, 1], boxes (N, K, 4) normalized xyxy of that frame -> (N, K, D); a zero-area box
        (a padding row) gets a zero feature."""
        n, k = boxes.shape[:2]
        h, w = images.shape[-2:]
        px = boxes.float() * boxes.new_tensor([w, h, w, h], dtype=torch.float32)  # (N, K, 4) pixels
        idx = torch.arange(n, device=boxes.device, dtype=torch.float32).repeat_interleave(k)[:, None]  # (N*K, 1)
        rois = torch.cat([idx, px.flatten(0, 1)], dim=1)  # (N*K, 5): frame index, x1, y1, x2, y2
        crops = roi_align(images.float(), rois, self.crop_hw, spatial_scale=1.0, sampling_ratio=2, aligned=True)
        feats = self.out(self.net((crops - self.mean) / self.std).flatten(1)).view(n, k, -1)  # (N, K, D)
        area = (px[..., 2] - px[..., 0]).clamp(min=0) * (px[..., 3] - px[..., 1]).clamp(min=0)  # (N, K)
        return feats * (area > 0).unsqueeze(-1).to(feats.dtype)


def mlp2(d_in: int, d_out: int) -> nn.Sequential:
    """The 2-layer projector: LN, Linear, GELU, Linear."""
    return nn.Sequential(nn.LayerNorm(d_in), nn.Linear(d_in, d_out), nn.GELU(), nn.Linear(d_out, d_out))


class VisionTower(nn.Module):
    """Encoder + grid pooling + projector (+ RoI projector). Frozen encoders run without gradients."""

    def __init__(self, config: RefertrackConfig, d_model: int):
        super().__init__()
        self.encoder = CnnEncoder(config) if config.vision_backbone == "cnn" else HfEncoder(config)
        self.frozen = config.freeze_vision_encoders
        if self.frozen:
            self.encoder.requires_grad_(False)
        self.size, self.fine_grid, self.coarse_grid = config.image_size, config.fine_grid, config.coarse_grid
        self.padding, self.resize = config.frame_padding, config.resize_mode
        self.projector = mlp2(self.encoder.out_dim, d_model)
        self.roi_projector = mlp2(self.encoder.out_dim, d_model) if config.catalog_appearance == "roi" else None
        self.roi_crop = RoiCropEncoder(config, d_model) if tuple(config.roi_crop_hw) != (0, 0) else None

    def train(self, mode: bool = True) -> VisionTower:
        super().train(mode)
        if self.frozen:
            self.encoder.eval()
        return self

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """(N, 3, h, w) in [0, 1] -> feature grid (N, C, g, g) float32."""
        frames = prepare_frames(images.float(), self.size, self.padding, self.resize)
        if self.frozen:
            with torch.no_grad():
                return self.encoder(frames).float()
        return self.encoder(frames).float()

    def fine_tokens(self, fmap: torch.Tensor) -> torch.Tensor:
        return self.projector(grid_pool(fmap, self.fine_grid))  # (N, 64, D)

    def coarse_tokens(self, fmap: torch.Tensor) -> torch.Tensor:
        return self.projector(grid_pool(fmap, self.coarse_grid))  # (N, 4, D)

    def roi_tokens(
        self,
        fmap: torch.Tensor,  # (N, C, g, g) the frame's feature grid
        boxes_sq: torch.Tensor,  # (N, K, 4) normalized to the padded square
        images: torch.Tensor | None = None,  # (N, 3, h, w) the frame, for the pixel crops (roi_crop_hw)
        boxes: torch.Tensor | None = None,  # (N, K, 4) normalized to that frame
    ) -> torch.Tensor:
        """The catalog's RoI tokens (N, K, D): pooled grid features, plus the pixel crops' when configured."""
        roi = self.roi_projector(roi_pool(fmap, boxes_sq))
        if self.roi_crop is None:
            return roi
        if images is None or boxes is None:
            raise ValueError("roi_crop_hw is set, so the RoI tokens need the frame's pixels and its boxes")
        return roi + self.roi_crop(images, boxes)

"""PyTorch counterparts written from the reference description (seer-reference.md sections 2 and 7), for tests.

Each module's attribute names reproduce the reference's state-dict keys, so `state_dict()` gives the source
formats the converters read: `MAEEncoder` the timm / facebookresearch MAE keys (7.1), `OpenAICLIPText` the
OpenAI CLIP text keys (7.2; scriptable, for a TorchScript archive), `SeerTrainable` exactly the trainable
keys of the reference's training checkpoint (7.3). Forward passes follow section 2 and use only torch
(and transformers' GPT-2 block for the backbone, as the reference does).
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F


def max_rel_error(ours, theirs) -> float:
    """max |ours - theirs| / max |theirs| over the whole output (what the parity tests bound by 1e-5)."""
    ours = np.asarray(ours, np.float64)
    theirs = np.asarray(theirs.detach().numpy() if hasattr(theirs, "detach") else theirs, np.float64)
    assert ours.shape == theirs.shape, (ours.shape, theirs.shape)
    return float(np.abs(ours - theirs).max() / np.abs(theirs).max())


def perturb(module: nn.Module, seed: int = 0, scale: float = 0.05) -> nn.Module:
    """Add noise to every parameter, so LayerNorm scales/biases and zero-initialised biases are not trivial."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            if p.requires_grad:  # fixed tables (sin-cos positions) stay as they are
                p.add_(torch.randn(p.shape, generator=g) * scale)
    return module


def sincos_table(width: int, grid: int) -> np.ndarray:
    """Section 2.8: first E/2 channels the column, last E/2 the row; each half [sin(p w), cos(p w)],
    w_k = 10000^(-k / (E/4)), k < E/4; tokens row-major; float64 then float32."""
    def half(pos):
        omega = 10000.0 ** (-np.arange(width // 4, dtype=np.float64) / (width / 4))
        angles = pos.reshape(-1, 1).astype(np.float64) * omega[None]
        return np.concatenate([np.sin(angles), np.cos(angles)], axis=1)

    rows, cols = np.divmod(np.arange(grid * grid), grid)
    return np.concatenate([half(cols), half(rows)], axis=1).astype(np.float32)


class TimmAttention(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x):
        b, n, c = x.shape
        q, k, v = self.qkv(x).reshape(b, n, 3, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)
        attn = torch.softmax(q @ k.transpose(-2, -1) * (c // self.heads) ** -0.5, dim=-1)
        return self.proj((attn @ v).transpose(1, 2).reshape(b, n, c))


class TimmMlp(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1, self.fc2 = nn.Linear(dim, hidden), nn.Linear(hidden, dim)

    def forward(self, x):
        return self.fc2(F.gelu(self.fc1(x)))


class TimmBlock(nn.Module):
    def __init__(self, dim: int, heads: int, eps: float, mlp_ratio: int = 4):
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(dim, eps=eps), nn.LayerNorm(dim, eps=eps)
        self.attn, self.mlp = TimmAttention(dim, heads), TimmMlp(dim, mlp_ratio * dim)

    def forward(self, x):
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class PatchEmbed(nn.Module):
    def __init__(self, patch: int, width: int):
        super().__init__()
        self.proj = nn.Conv2d(3, width, patch, stride=patch)


class MAEEncoder(nn.Module):
    """MAE ViT encoder, timm names; forward = `forward_encoder(x, mask_ratio=0)` without the shuffle (7.1, 2.2)."""

    def __init__(self, image: int = 32, patch: int = 8, width: int = 64, depth: int = 2, heads: int = 4,
                 mlp_ratio: int = 4):
        super().__init__()
        grid = image // patch
        self.patch_embed = PatchEmbed(patch, width)
        self.cls_token = nn.Parameter(torch.randn(1, 1, width) * 0.02)
        table = np.concatenate([np.zeros((1, width), np.float32), sincos_table(width, grid)])
        self.pos_embed = nn.Parameter(torch.from_numpy(table)[None], requires_grad=False)
        self.blocks = nn.ModuleList([TimmBlock(width, heads, 1e-6, mlp_ratio) for _ in range(depth)])
        self.norm = nn.LayerNorm(width, eps=1e-6)

    def forward(self, images):  # (N, 3, H, W) -> (N, 1 + P, width)
        x = self.patch_embed.proj(images).flatten(2).transpose(1, 2) + self.pos_embed[:, 1:]
        cls = (self.cls_token + self.pos_embed[:, :1]).expand(x.shape[0], -1, -1)
        x = torch.cat([cls, x], dim=1)
        for block in self.blocks:
            x = block(x)
        return self.norm(x)


class QuickGELU(nn.Module):
    def forward(self, x):
        return x * torch.sigmoid(1.702 * x)


class ResidualAttentionBlock(nn.Module):
    def __init__(self, width: int, heads: int):
        super().__init__()
        self.ln_1, self.ln_2 = nn.LayerNorm(width), nn.LayerNorm(width)
        self.attn = nn.MultiheadAttention(width, heads)
        self.mlp = nn.Sequential(OrderedDict(c_fc=nn.Linear(width, 4 * width), gelu=QuickGELU(),
                                             c_proj=nn.Linear(4 * width, width)))

    def forward(self, x, mask):  # x (L, N, width), sequence first as OpenAI's
        h = self.ln_1(x)
        x = x + self.attn(h, h, h, need_weights=False, attn_mask=mask)[0]
        return x + self.mlp(self.ln_2(x))


class Transformer(nn.Module):
    def __init__(self, width: int, layers: int, heads: int):
        super().__init__()
        self.resblocks = nn.ModuleList([ResidualAttentionBlock(width, heads) for _ in range(layers)])


class VisualStub(nn.Module):
    """Stands for OpenAI's visual tower: keys under `visual.` that the converter must ignore."""

    def __init__(self, width: int, embed: int):
        super().__init__()
        self.conv1 = nn.Conv2d(3, width, 4, stride=4, bias=False)
        self.ln_post = nn.LayerNorm(width)
        self.proj = nn.Parameter(torch.randn(width, embed) * 0.02)


class OpenAICLIPText(nn.Module):
    """OpenAI CLIP with the text tower in full (`encode_text` as forward) and a stub visual tower (7.2, 2.4)."""

    def __init__(self, vocab: int = 49408, context: int = 77, width: int = 128, layers: int = 2, embed: int = 64):
        super().__init__()
        heads = width // 64  # OpenAI's rule
        self.token_embedding = nn.Embedding(vocab, width)
        self.positional_embedding = nn.Parameter(torch.randn(context, width) * 0.01)
        self.transformer = Transformer(width, layers, heads)
        self.ln_final = nn.LayerNorm(width)
        self.text_projection = nn.Parameter(torch.randn(width, embed) * width ** -0.5)
        self.logit_scale = nn.Parameter(torch.tensor(4.6052))
        self.visual = VisualStub(32, embed)
        for name, value in (("input_resolution", 224), ("context_length", context), ("vocab_size", vocab)):
            self.register_buffer(name, torch.tensor(value))

    def forward(self, text):  # (N, context) int64 -> (N, embed)
        context = self.positional_embedding.shape[0]
        mask = torch.full((context, context), float("-inf")).triu(1)  # OpenAI keeps it out of the state dict
        x = (self.token_embedding(text) + self.positional_embedding).permute(1, 0, 2)
        for block in self.transformer.resblocks:
            x = block(x, mask)
        x = self.ln_final(x.permute(1, 0, 2))
        return x[torch.arange(x.shape[0]), text.argmax(dim=-1)] @ self.text_projection


class PerceiverAttention(nn.Module):
    def __init__(self, dim: int, heads: int, dim_head: int):
        super().__init__()
        self.heads, self.scale = heads, dim_head ** -0.5
        inner = heads * dim_head
        self.norm_media, self.norm_latents = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.to_q = nn.Linear(dim, inner, bias=False)
        self.to_kv = nn.Linear(dim, 2 * inner, bias=False)
        self.to_out = nn.Linear(inner, dim, bias=False)

    def forward(self, media, latents):
        media, latents = self.norm_media(media), self.norm_latents(latents)
        q = self.to_q(latents)
        k, v = self.to_kv(torch.cat([media, latents], dim=-2)).chunk(2, dim=-1)
        split = lambda t: t.reshape(t.shape[0], t.shape[1], self.heads, -1).transpose(1, 2)  # heads major
        q, k, v = split(q) * self.scale, split(k), split(v)
        out = torch.softmax(q @ k.transpose(-2, -1), dim=-1) @ v
        return self.to_out(out.transpose(1, 2).reshape(latents.shape[0], latents.shape[1], -1))


class PerceiverResampler(nn.Module):
    def __init__(self, dim: int, depth: int, heads: int, dim_head: int, num_latents: int, ff_mult: int = 4):
        super().__init__()
        self.latents = nn.Parameter(torch.randn(num_latents, dim))
        self.layers = nn.ModuleList([nn.ModuleList([
            PerceiverAttention(dim, heads, dim_head),
            nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, ff_mult * dim, bias=False), nn.GELU(),
                          nn.Linear(ff_mult * dim, dim, bias=False))]) for _ in range(depth)])
        self.norm = nn.LayerNorm(dim)

    def forward(self, media):  # (N, P, dim) -> (N, Q, dim)
        x = self.latents.expand(media.shape[0], -1, -1)
        for attn, ff in self.layers:
            x = attn(media, x) + x
            x = ff(x) + x
        return self.norm(x)


class GPT2Stack(nn.Module):
    """The reference backbone: HF GPT-2 blocks + ln_f, no embeddings; `mask` additive (L, L)."""

    def __init__(self, dim: int, layers: int, heads: int):
        super().__init__()
        from transformers import GPT2Config
        from transformers.models.gpt2.modeling_gpt2 import GPT2Block

        config = GPT2Config(n_embd=dim, n_layer=layers, n_head=heads, vocab_size=1)
        config._attn_implementation = "eager"
        self.h = nn.ModuleList([GPT2Block(config, layer_idx=i) for i in range(layers)])
        self.ln_f = nn.LayerNorm(dim, eps=config.layer_norm_epsilon)

    def forward(self, x, mask):
        for block in self.h:
            out = block(x, attention_mask=mask[None, None])
            x = out[0] if isinstance(out, tuple) else out
        return self.ln_f(x)


def additive(mask_bool: np.ndarray) -> torch.Tensor:
    """A boolean allowed-mask -> the reference's additive float mask (0 allowed, -inf blocked)."""
    return torch.where(torch.from_numpy(np.asarray(mask_bool)), 0.0, float("-inf"))


class SeerTrainable(nn.Module):
    """Every trainable module of the reference Seer, under the reference's names (section 7.3), dead ones included."""

    def __init__(self, d: int = 32, layers: int = 2, heads: int = 2, q: int = 2, no: int = 4, a: int = 3, k: int = 4,
                 vit_width: int = 64, text_embed: int = 64, patch: int = 8, image: int = 32, resampler_depth: int = 2,
                 resampler_heads: int = 2, resampler_dim_head: int = 16, decoder_depth: int = 2, decoder_heads: int = 2):
        super().__init__()
        self.no, self.patches = no, (image // patch) ** 2
        lin = nn.Linear
        self.text_projector = lin(text_embed, d)
        self.arm_state_encoder, self.gripper_state_encoder, self.state_projector = lin(6, d), lin(2, d), lin(2 * d, d)
        self.action_pose_encoder, self.action_gripper_position_encoder = lin(6, d), lin(2, d)
        self.action_projector = lin(2 * d, d)
        self.perceiver_resampler = PerceiverResampler(vit_width, resampler_depth, resampler_heads, resampler_dim_head, q)
        self.image_primary_projector, self.image_wrist_projector = lin(vit_width, d), lin(vit_width, d)
        self.cls_token_primary_projector, self.cls_token_wrist_projector = lin(vit_width, d), lin(vit_width, d)
        self.action_pred_token = nn.Parameter(torch.randn(1, 1, a, d) * 0.02)
        self.obs_tokens = nn.Parameter(torch.randn(1, 1, 2 * no, d) * 0.02)
        self.embedding_layer_norm = nn.LayerNorm(d)
        self.transformer_backbone_position_embedding = nn.Parameter(torch.randn(1, k, 1, d) * 0.02)
        self.transformer_backbone = GPT2Stack(d, layers, heads)
        self.action_decoder = nn.Sequential(lin(d, d // 2), nn.ReLU(), lin(d // 2, d // 2), nn.ReLU())
        self.arm_action_decoder = nn.Sequential(lin(d // 2, 6), nn.Tanh())
        self.gripper_action_decoder = nn.Sequential(lin(d // 2, 1), nn.Sigmoid())
        self.recon_state_decoder = nn.Sequential(lin(d, d // 2), nn.ReLU(), lin(d // 2, d // 2), nn.ReLU())
        self.recon_arm_state_decoder = nn.Sequential(lin(d // 2, 6), nn.Tanh())
        self.recon_gripper_state_decoder = nn.Sequential(lin(d // 2, 1), nn.Sigmoid())
        self.mask_token = nn.Parameter(torch.randn(1, 1, d) * 0.02)
        self.image_decoder_obs_pred_projector = lin(d, d)
        self.image_decoder = nn.Sequential(*[TimmBlock(d, decoder_heads, 1e-5) for _ in range(decoder_depth)])
        self.image_decoder_norm = nn.LayerNorm(d)
        self.image_decoder_pred = lin(d, 3 * patch * patch)
        positions = np.concatenate([sincos_table(d, int(round(no ** 0.5))), sincos_table(d, image // patch)])
        self.register_buffer("decoder_positions", torch.from_numpy(positions), persistent=False)

    # ---- the reference's readouts and encoders, module by module (section 2) ---------------------------
    def encode_state(self, state, gripper_width: bool = False):  # (..., 7) or (..., 8) -> (..., D)
        gripper = state[..., 6:8] if gripper_width else F.one_hot((state[..., 6] >= 1).long(), 2).to(state.dtype)
        return self.state_projector(torch.cat([self.arm_state_encoder(state[..., :6]),
                                               self.gripper_state_encoder(gripper)], dim=-1))

    def decode_actions(self, h):  # (..., D) -> arm (..., 6), gripper probability (..., 1)
        h = self.action_decoder(h)
        return self.arm_action_decoder(h), self.gripper_action_decoder(h)

    def decode_foresight(self, frs):  # (B, K, 2 No, D) -> (B, K, 2, P, 3 p^2)
        b, k, _, d = frs.shape
        x = self.image_decoder_obs_pred_projector(frs).reshape(b * k * 2, self.no, d)
        x = torch.cat([x, self.mask_token.expand(x.shape[0], self.patches, d)], dim=1) + self.decoder_positions
        x = self.image_decoder_pred(self.image_decoder_norm(self.image_decoder(x)[:, self.no:]))
        return x.reshape(b, k, 2, self.patches, -1)

    def forward(self, vision: MAEEncoder, text: OpenAICLIPText, images, state, tokens, mask):
        """images (B, K, 2, 3, H, W), state (B, K, 7), tokens (B, 77), mask additive (K T, K T)."""
        b, k = state.shape[:2]
        feats = vision(images.flatten(0, 2))
        latents = self.perceiver_resampler(feats[:, 1:]).reshape(b, k, 2, -1, feats.shape[-1])
        cls = feats[:, 0].reshape(b, k, 2, -1)
        d = self.obs_tokens.shape[-1]
        lang = self.text_projector(text(tokens))[:, None, None].expand(b, k, 1, d)
        x = torch.cat([lang, self.encode_state(state)[:, :, None],
                       self.image_primary_projector(latents[:, :, 0]), self.image_wrist_projector(latents[:, :, 1]),
                       self.cls_token_primary_projector(cls[:, :, 0])[:, :, None],
                       self.cls_token_wrist_projector(cls[:, :, 1])[:, :, None],
                       self.obs_tokens.expand(b, k, -1, d), self.action_pred_token.expand(b, k, -1, d)], dim=2)
        x = x + self.transformer_backbone_position_embedding[:, :k]
        t = x.shape[2]
        x = self.transformer_backbone(self.embedding_layer_norm(x.reshape(b, k * t, d)), mask).reshape(b, k, t, d)
        num_inv, num_frs = self.action_pred_token.shape[2], self.obs_tokens.shape[2]
        arm, gripper = self.decode_actions(x[:, :, t - num_inv:])
        return arm, gripper, self.decode_foresight(x[:, :, t - num_inv - num_frs:t - num_inv])


def reference_checkpoint(model: SeerTrainable, epoch: int = 4, ddp: bool = True) -> dict:
    """The reference's `<epoch>.pth` content: trainable weights only, DDP-prefixed, plus optimizer/scheduler."""
    state = OrderedDict((("module." if ddp else "") + k, v.detach().clone()) for k, v in model.state_dict().items())
    return {"epoch": epoch, "model_state_dict": state,
            "optimizer_state_dict": {"state": {}, "param_groups": [{"lr": 1e-3, "params": list(range(len(state)))}]},
            "lr_scheduler_state_dict": {"last_epoch": 10, "base_lrs": [1e-3], "_step_count": 11}}


def small_config():
    """A `tiny`-like ModelConfig whose encoders fit the source formats (OpenAI's heads = width // 64)."""
    from dataclasses import replace

    from seer_jax.config import TINY

    return replace(TINY, vit_width=64, vit_depth=2, vit_heads=4, text_width=128, text_layers=2, text_heads=2,
                   text_embed_dim=64, resampler_depth=2, decoder_depth=2)


def seer_trainable(cfg, seed: int = 0) -> SeerTrainable:
    """A random reference `SeerTrainable` with the shapes of a seer-jax ModelConfig."""
    torch.manual_seed(seed)
    return SeerTrainable(
        d=cfg.hidden_dim, layers=cfg.num_layers, heads=cfg.num_heads, q=cfg.num_resampler_query,
        no=cfg.num_obs_token_per_image, a=cfg.action_pred_steps, k=cfg.seq_len, vit_width=cfg.vit_width,
        text_embed=cfg.text_embed_dim, patch=cfg.patch_size, image=cfg.image_size, resampler_depth=cfg.resampler_depth,
        resampler_heads=cfg.resampler_heads, resampler_dim_head=cfg.resampler_dim_head, decoder_depth=cfg.decoder_depth,
        decoder_heads=cfg.decoder_heads).eval()


def torch_models(cfg, seed: int = 0) -> tuple[SeerTrainable, MAEEncoder, OpenAICLIPText]:
    """Random PyTorch reference modules (Seer trainable part, MAE, OpenAI CLIP) with a ModelConfig's shapes."""
    seer = seer_trainable(cfg, seed)
    vision = MAEEncoder(cfg.image_size, cfg.patch_size, cfg.vit_width, cfg.vit_depth, cfg.vit_heads, cfg.vit_mlp_ratio)
    text = OpenAICLIPText(cfg.text_vocab_size, cfg.text_context, cfg.text_width, cfg.text_layers, cfg.text_embed_dim)
    return seer, vision.eval(), text.eval()

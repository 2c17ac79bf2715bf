"""A learned instruction embedding: the mean of trainable embeddings of the instruction's CLIP BPE tokens.

For training without pretrained CLIP weights (the sim presets). It reads the same token ids (B, 77) as the
CLIP text tower and returns a (B, embed_dim) feature, so everything downstream is shared. Each task's
instructions are separated as far as their words differ, and a paraphrase lands near the instructions it
shares words with; word order is not seen ("a on b" equals "b on a").
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import linen as nn

SOT_TOKEN, EOT_TOKEN, PAD_TOKEN = 49406, 49407, 0  # CLIP's start and end of text, and its padding id


class BagOfTokens(nn.Module):
    vocab_size: int = 49408
    context_length: int = 77
    embed_dim: int = 64

    @nn.compact
    def __call__(self, token_ids):
        """token_ids (B, context_length) int -> (B, embed_dim): the mean embedding of the word tokens."""
        if token_ids.ndim != 2 or token_ids.shape[1] != self.context_length:
            raise ValueError(f"the instruction embedding expects token ids (B, {self.context_length}), "
                             f"got {token_ids.shape}")
        x = nn.Embed(self.vocab_size, self.embed_dim, embedding_init=nn.initializers.normal(1.0),
                     name="token_embedding")(token_ids)
        words = ((token_ids != PAD_TOKEN) & (token_ids != SOT_TOKEN) & (token_ids != EOT_TOKEN))[..., None]
        count = jnp.maximum(words.sum(axis=1), 1)
        return nn.LayerNorm(epsilon=1e-5, name="ln")((x * words).sum(axis=1) / count)
